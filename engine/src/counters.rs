//! What a frame costs the host in round trips: how many submissions it
//! made, how often the host blocked on the GPU, why, and for how long.
//!
//! On lavapipe a host wait is almost free (the "GPU" is the host's own
//! cores); on a discrete GPU every submit → wait → readback leaves the GPU
//! idle for tens of microseconds. These counters make that cost visible on
//! any device. They are counted in exactly two places, both in `Device`:
//! its one submit function (every `vkQueueSubmit`) and its one blocking
//! wait (every `vkWaitSemaphores` and `vkDeviceWaitIdle`), so nothing that
//! submits or waits can go uncounted. Callers take a [`HostCounters`]
//! snapshot before and after a frame and report the difference.

use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::Duration;

/// Why the host blocks on the GPU: every wait names one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Wait {
    /// A frame's results (image, counters, timings) are read on the host.
    Readback,
    /// The host-written buffers of a frame slot are still read by the
    /// frame that used the slot before.
    FrameSlot,
    /// Staging space: the ring's oldest chunk is still being copied.
    Staging,
    /// A one-off staged upload or setup submission (buffers, textures,
    /// pool layout) that the caller needs finished.
    Setup,
    /// The GPU tracer reads a batch's queue lengths to choose the next cell.
    TraceBatch,
    /// A swapchain slot's semaphores are still used by an earlier frame.
    Present,
    /// Everything submitted (teardown, swapchain recreation).
    Idle,
}

impl Wait {
    /// The reason's name in `--json` (`host_wait_reasons`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Readback => "readback",
            Self::FrameSlot => "frame_slot",
            Self::Staging => "staging",
            Self::Setup => "setup",
            Self::TraceBatch => "trace_batch",
            Self::Present => "present",
            Self::Idle => "idle",
        }
    }
}

/// Totals since the device was created, or (from [`HostCounters::since`])
/// over an interval such as one frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct HostCounters {
    /// `vkQueueSubmit` calls (compute queue and upload lane).
    pub submissions: u64,
    /// Points where the host waited for the GPU's results (counted whether
    /// or not they were already there).
    pub host_waits: u64,
    /// Reason name → waits for it.
    pub host_wait_reasons: BTreeMap<String, u64>,
    /// Wall time the host actually spent blocked in those waits.
    pub host_blocked_ms: f64,
    /// Bytes of images copied back to the host (frames, node images,
    /// screenshots; not the small counter and timing readbacks).
    pub image_readback_bytes: u64,
}

impl HostCounters {
    /// What happened between snapshot `earlier` and this one.
    pub fn since(&self, earlier: &Self) -> Self {
        let mut reasons = BTreeMap::new();
        for (k, &v) in &self.host_wait_reasons {
            let d = v - earlier.host_wait_reasons.get(k).copied().unwrap_or(0);
            if d > 0 {
                reasons.insert(k.clone(), d);
            }
        }
        Self {
            submissions: self.submissions - earlier.submissions,
            host_waits: self.host_waits - earlier.host_waits,
            host_wait_reasons: reasons,
            host_blocked_ms: (self.host_blocked_ms - earlier.host_blocked_ms).max(0.0),
            image_readback_bytes: self.image_readback_bytes - earlier.image_readback_bytes,
        }
    }

    /// Adds `other`'s counts to these (two parts of one frame).
    pub fn add(&mut self, other: &Self) {
        self.submissions += other.submissions;
        self.host_waits += other.host_waits;
        for (k, &v) in &other.host_wait_reasons {
            *self.host_wait_reasons.entry(k.clone()).or_default() += v;
        }
        self.host_blocked_ms += other.host_blocked_ms;
        self.image_readback_bytes += other.image_readback_bytes;
    }

    /// Blocking waits for `why`.
    pub fn waits_for(&self, why: Wait) -> u64 {
        self.host_wait_reasons.get(why.name()).copied().unwrap_or(0)
    }
}

/// The device's running totals (shared by every thread that submits).
#[derive(Debug, Default)]
pub(crate) struct Counters(Mutex<HostCounters>);

impl Counters {
    pub(crate) fn submitted(&self) {
        self.lock().submissions += 1;
    }

    pub(crate) fn blocked(&self, why: Wait, took: Duration) {
        let mut c = self.lock();
        c.host_waits += 1;
        *c.host_wait_reasons
            .entry(why.name().to_string())
            .or_default() += 1;
        c.host_blocked_ms += took.as_secs_f64() * 1e3;
    }

    pub(crate) fn read_back(&self, bytes: u64) {
        self.lock().image_readback_bytes += bytes;
    }

    pub(crate) fn snapshot(&self) -> HostCounters {
        self.lock().clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HostCounters> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_interval_counts_only_what_happened_in_it() {
        let c = Counters::default();
        c.submitted();
        c.blocked(Wait::Setup, Duration::from_millis(2));
        let before = c.snapshot();
        c.submitted();
        c.submitted();
        c.blocked(Wait::Readback, Duration::from_millis(1));
        let d = c.snapshot().since(&before);
        assert_eq!(d.submissions, 2);
        assert_eq!(d.host_waits, 1);
        assert_eq!(d.waits_for(Wait::Readback), 1);
        assert_eq!(d.waits_for(Wait::Setup), 0);
        assert!(!d.host_wait_reasons.contains_key("setup"));
        assert!((d.host_blocked_ms - 1.0).abs() < 0.5);
    }
}

/// The source check behind the counters' promise: every call that submits
/// to a queue or blocks on the GPU is inside `Device`'s two counted
/// functions.
#[cfg(test)]
mod one_place {
    use std::path::Path;

    /// Calls that submit or block, and the functions allowed to make them.
    const SUBMITS: &[&str] = &["queue_submit", "queue_submit2"];
    const WAITS: &[&str] = &[
        "wait_for_fences",
        "wait_semaphores",
        "queue_wait_idle",
        "device_wait_idle",
    ];

    /// `(file, enclosing fn, call)` of each submit or wait call in `src`.
    fn calls(src: &str) -> Vec<(usize, String, &'static str)> {
        let mut found = Vec::new();
        for &call in SUBMITS.iter().chain(WAITS) {
            let pat = format!(".{call}(");
            for (at, _) in src.match_indices(&pat) {
                let line_start = src[..at].rfind('\n').map_or(0, |i| i + 1);
                if src[line_start..at].contains("//") {
                    continue;
                }
                // `SubmitInfo::wait_semaphores(&sems)` is a builder (one
                // argument); the device's wait takes two.
                let args = &src[at + pat.len()..];
                if call == "wait_semaphores" && !two_arguments(args) {
                    continue;
                }
                found.push((at, enclosing_fn(&src[..at]), call));
            }
        }
        found
    }

    fn two_arguments(args: &str) -> bool {
        let mut depth = 0;
        for c in args.chars() {
            match c {
                '(' | '[' | '{' => depth += 1,
                ')' | ']' | '}' if depth == 0 => return false,
                ')' | ']' | '}' => depth -= 1,
                ',' if depth == 0 => return true,
                _ => {}
            }
        }
        false
    }

    fn enclosing_fn(before: &str) -> String {
        before
            .rmatch_indices("fn ")
            .find_map(|(i, _)| {
                let name: String = before[i + 3..]
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                (!name.is_empty()).then_some(name)
            })
            .unwrap_or_default()
    }

    fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).expect("engine/src").flatten() {
            let p = e.path();
            if p.is_dir() {
                rust_files(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }

    #[test]
    fn only_the_device_submits_and_waits() {
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
        let mut files = Vec::new();
        rust_files(&src, &mut files);
        let mut outside = Vec::new();
        let mut inside = 0;
        for f in &files {
            let text = std::fs::read_to_string(f).expect("source");
            // This file names the calls in its patterns.
            if f.ends_with("counters.rs") {
                continue;
            }
            for (at, func, call) in calls(&text) {
                let allowed = f.ends_with("device.rs")
                    && match call {
                        c if SUBMITS.contains(&c) => func == "queue_submit_one",
                        _ => func == "block",
                    };
                if allowed {
                    inside += 1;
                } else {
                    let line = text[..at].lines().count();
                    outside.push(format!("{}:{line} {call} in fn {func}", f.display()));
                }
            }
        }
        assert!(
            outside.is_empty(),
            "uncounted submits or waits: {outside:#?}"
        );
        // The submit, the semaphore wait and the idle wait themselves.
        assert_eq!(inside, 3, "the counted functions were not found");
    }

    #[test]
    fn the_check_finds_a_wait_outside() {
        let src = "fn sneaky() {\n    unsafe { d.raw.wait_semaphores(&info, u64::MAX) };\n}\n\
                   fn fine() { let i = vk::SubmitInfo::default().wait_semaphores(&s); }\n\
                   fn also() { // d.raw.queue_submit(q, &[s], f)\n}\n";
        let c = calls(src);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!((c[0].1.as_str(), c[0].2), ("sneaky", "wait_semaphores"));
    }
}
