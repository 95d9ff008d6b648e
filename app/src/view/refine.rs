//! Progressive refinement: while the camera or the settings keep changing,
//! draw coarse frames (half the pixels per side, twice the step); once
//! nothing has changed for [`QUIET`], draw one frame at full quality and
//! then nothing more. Bricks not yet streamed (at most a few new ones per
//! frame, so streaming never stalls the window) keep full-quality frames
//! coming until one is complete. That last state is *settled* (streaming
//! done, refinement finished); tests and scripts wait for it. Time is passed in, so tests need no clock.

use std::time::{Duration, Instant};

/// How long input must be quiet before the full-quality frame.
pub const QUIET: Duration = Duration::from_millis(150);
/// A coarse frame's pixels per side, as a divisor of the window's.
pub const COARSE_SCALE: u32 = 2;
/// A coarse frame's step, as a multiple of the chosen one.
pub const COARSE_STEP: f32 = 2.0;

/// How good the next frame is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quality {
    Coarse,
    Full,
}

impl Quality {
    /// The render size for a window of `w × h` pixels.
    pub fn size(self, (w, h): (u32, u32)) -> (u32, u32) {
        match self {
            Quality::Full => (w, h),
            Quality::Coarse => (w.div_ceil(COARSE_SCALE), h.div_ceil(COARSE_SCALE)),
        }
    }
}

/// What the window should do next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Next {
    Draw(Quality),
    /// Nothing to draw before this time (then the full-quality frame).
    WaitUntil(Instant),
    /// Settled: draw nothing until something changes.
    Idle,
}

/// The refinement state of the window.
#[derive(Clone, Debug)]
pub struct Refinement {
    /// A change not yet shown by any frame.
    unshown: bool,
    /// A change not yet shown at full quality.
    unrefined: bool,
    last_change: Option<Instant>,
}

impl Default for Refinement {
    /// Nothing shown yet: the first frame is drawn at full quality at once.
    fn default() -> Self {
        Self {
            unshown: true,
            unrefined: true,
            last_change: None,
        }
    }
}

impl Refinement {
    /// The view or a setting changed at `now`.
    pub fn changed(&mut self, now: Instant) {
        self.unshown = true;
        self.unrefined = true;
        self.last_change = Some(now);
    }

    fn quiet_at(&self) -> Option<Instant> {
        self.last_change.map(|t| t + QUIET)
    }

    /// What to do at `now`.
    pub fn next(&self, now: Instant) -> Next {
        let quiet = self.quiet_at().is_none_or(|q| now >= q);
        match (self.unshown, self.unrefined, quiet) {
            (_, true, true) => Next::Draw(Quality::Full),
            (true, _, false) => Next::Draw(Quality::Coarse),
            (false, true, false) => Next::WaitUntil(self.quiet_at().unwrap_or(now)),
            (_, false, _) => Next::Idle,
        }
    }

    /// A frame of quality `q` was presented; `complete` unless bricks it
    /// needed were deferred to later frames (then full-quality frames go
    /// on until one is complete).
    pub fn presented(&mut self, q: Quality, complete: bool) {
        self.unshown = false;
        if q == Quality::Full && complete {
            self.unrefined = false;
        }
    }

    /// Every change is shown at full quality.
    pub fn settled(&self) -> bool {
        !self.unshown && !self.unrefined
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_frame_is_full_and_then_the_window_settles() {
        let t = Instant::now();
        let mut r = Refinement::default();
        assert!(!r.settled());
        assert_eq!(r.next(t), Next::Draw(Quality::Full));
        r.presented(Quality::Full, true);
        assert!(r.settled());
        assert_eq!(r.next(t), Next::Idle);
    }

    #[test]
    fn moving_draws_coarse_frames_then_one_full_frame_after_quiet() {
        let t0 = Instant::now();
        let mut r = Refinement::default();
        r.presented(Quality::Full, true);
        // A drag: every event is shown coarse at once.
        for i in 0..5 {
            let t = t0 + Duration::from_millis(20 * i);
            r.changed(t);
            assert_eq!(r.next(t), Next::Draw(Quality::Coarse));
            r.presented(Quality::Coarse, true);
            assert!(!r.settled());
        }
        let last = t0 + Duration::from_millis(80);
        // Shown coarse, not yet quiet: wait, do not redraw.
        let soon = last + Duration::from_millis(10);
        assert_eq!(r.next(soon), Next::WaitUntil(last + QUIET));
        // Quiet: the full frame, then settled.
        assert_eq!(r.next(last + QUIET), Next::Draw(Quality::Full));
        r.presented(Quality::Full, true);
        assert!(r.settled());
        assert_eq!(r.next(last + QUIET * 10), Next::Idle);
    }

    #[test]
    fn a_change_after_quiet_goes_straight_to_full_quality() {
        let t0 = Instant::now();
        let mut r = Refinement::default();
        r.presented(Quality::Full, true);
        r.changed(t0);
        // Asked only after the quiet time (a slow frame, a key press long
        // ago): no coarse frame first.
        assert_eq!(r.next(t0 + QUIET * 2), Next::Draw(Quality::Full));
    }

    #[test]
    fn streaming_keeps_drawing_full_frames_until_one_is_complete() {
        let t0 = Instant::now();
        let mut r = Refinement::default();
        r.presented(Quality::Full, false);
        assert!(!r.settled());
        assert_eq!(r.next(t0), Next::Draw(Quality::Full));
        r.presented(Quality::Full, false);
        assert_eq!(r.next(t0), Next::Draw(Quality::Full));
        r.presented(Quality::Full, true);
        assert!(r.settled());
        // While moving, incomplete coarse frames do not hold refinement up.
        r.changed(t0);
        r.presented(Quality::Coarse, false);
        assert_eq!(r.next(t0), Next::WaitUntil(t0 + QUIET));
    }

    #[test]
    fn coarse_frames_have_a_quarter_of_the_pixels() {
        assert_eq!(Quality::Coarse.size((512, 511)), (256, 256));
        assert_eq!(Quality::Coarse.size((1, 1)), (1, 1));
        assert_eq!(Quality::Full.size((512, 511)), (512, 511));
    }
}
