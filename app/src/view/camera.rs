//! The viewer's orbit camera and what mouse input does to it, free of any
//! window so that tests drive it with synthetic events. Untouched, it gives
//! exactly the camera `flexblock render` gives for the same arguments (the
//! same `render::camera`), so a settled window shows the offscreen image.

use flexblock_raytrace::{Camera, Projection};
use glam::Vec3;

/// Degrees of orbit per pixel of drag.
pub const DEG_PER_PIXEL: f32 = 0.25;
/// Distance factor per wheel notch (in: smaller).
pub const ZOOM_PER_NOTCH: f32 = 0.9;
/// Highest |elevation| an orbit reaches, in degrees (the pole is singular).
pub const MAX_ELEVATION: f32 = 89.0;

/// A mouse gesture, in window pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Gesture {
    /// Left drag: orbit (right: azimuth decreases, so the volume turns with
    /// the mouse; down: elevation increases).
    Orbit { dx: f32, dy: f32 },
    /// Right or shift-left drag: move the target in the view plane.
    Pan { dx: f32, dy: f32 },
    /// Wheel notches (positive: towards the volume).
    Zoom { notches: f32 },
}

/// Where the camera is: orbit parameters around a target, or a camera
/// placed by `--eye`, kept until the first gesture turns it into an orbit.
#[derive(Clone, Copy, Debug)]
pub struct Pose {
    pub target: Vec3,
    pub distance: f32,
    pub azimuth: f32,
    pub elevation: f32,
    pub projection: Projection,
    explicit: Option<Camera>,
}

/// The viewer's camera: the pose now, the pose it started from.
#[derive(Clone, Debug)]
pub struct OrbitCamera {
    pub pose: Pose,
    start: Pose,
    /// Box diagonal: the closest zoom scales with it.
    diagonal: f32,
}

impl OrbitCamera {
    /// The orbit `render` would use: `camera` is the render's camera (from
    /// `render::camera`); `orbit` its azimuth, elevation and distance in
    /// world units when it is an orbit, `None` when placed by `--eye`.
    pub fn new(camera: Camera, orbit: Option<(f32, f32, f32)>, diagonal: f32) -> Self {
        let (azimuth, elevation, distance, explicit) = match orbit {
            Some((az, el, d)) => (az, el, d, None),
            None => {
                let v = camera.eye - camera.target;
                let d = v.length().max(1e-6);
                let el = (v.y / d).clamp(-1.0, 1.0).asin().to_degrees();
                let az = v.x.atan2(v.z).to_degrees();
                (az, el.clamp(-MAX_ELEVATION, MAX_ELEVATION), d, Some(camera))
            }
        };
        let pose = Pose {
            target: camera.target,
            distance,
            azimuth,
            elevation,
            projection: camera.projection,
            explicit,
        };
        Self {
            pose,
            start: pose,
            diagonal,
        }
    }

    /// The camera to render with.
    pub fn camera(&self) -> Camera {
        let p = &self.pose;
        match &p.explicit {
            Some(c) => *c,
            None => Camera::orbit(p.target, p.distance, p.azimuth, p.elevation, p.projection),
        }
    }

    /// Back to the camera it started with.
    pub fn reset(&mut self) {
        self.pose = self.start;
    }

    /// Applies a gesture made in a window `height` pixels tall.
    pub fn apply(&mut self, g: Gesture, height: u32) {
        let camera = self.camera();
        let p = &mut self.pose;
        p.explicit = None;
        match g {
            Gesture::Orbit { dx, dy } => {
                p.azimuth = (p.azimuth - dx * DEG_PER_PIXEL).rem_euclid(360.0);
                p.elevation =
                    (p.elevation + dy * DEG_PER_PIXEL).clamp(-MAX_ELEVATION, MAX_ELEVATION);
            }
            Gesture::Pan { dx, dy } => {
                let c = camera;
                let forward = (c.target - c.eye).normalize_or_zero();
                let right = forward.cross(c.up).normalize_or_zero();
                let up = right.cross(forward);
                // One window height spans the view's height at the target.
                let view_height = match p.projection {
                    Projection::Perspective { fovy_deg } => {
                        2.0 * p.distance * (fovy_deg.to_radians() / 2.0).tan()
                    }
                    Projection::Orthographic { height } => height,
                };
                let per_pixel = view_height / height.max(1) as f32;
                p.target += (-dx * right + dy * up) * per_pixel;
            }
            Gesture::Zoom { notches } => {
                let f = ZOOM_PER_NOTCH.powf(notches);
                let min = self.diagonal * 1e-3;
                p.distance = (p.distance * f).max(min);
                if let Projection::Orthographic { height } = &mut p.projection {
                    *height = (*height * f).max(min);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn orbit() -> OrbitCamera {
        let p = Projection::Perspective { fovy_deg: 40.0 };
        let c = Camera::orbit(Vec3::ZERO, 10.0, 30.0, 20.0, p);
        OrbitCamera::new(c, Some((30.0, 20.0, 10.0)), 8.0)
    }

    #[test]
    fn untouched_it_is_the_render_camera() {
        let o = orbit();
        let c = o.camera();
        let want = Camera::orbit(
            Vec3::ZERO,
            10.0,
            30.0,
            20.0,
            Projection::Perspective { fovy_deg: 40.0 },
        );
        assert_eq!((c.eye, c.target, c.up), (want.eye, want.target, want.up));
    }

    #[test]
    fn dragging_orbits_and_clamps_at_the_poles() {
        let mut o = orbit();
        o.apply(Gesture::Orbit { dx: 10.0, dy: 0.0 }, 512);
        assert!((o.pose.azimuth - (30.0 - 10.0 * DEG_PER_PIXEL)).abs() < 1e-4);
        o.apply(
            Gesture::Orbit {
                dx: 0.0,
                dy: 10_000.0,
            },
            512,
        );
        assert_eq!(o.pose.elevation, MAX_ELEVATION);
        let c = o.camera();
        assert!(c.validate().is_ok(), "valid camera at the pole clamp");
        assert!(((c.eye - c.target).length() - 10.0).abs() < 1e-3);
        // A full turn of drags comes back.
        let mut o = orbit();
        let az = o.pose.azimuth;
        o.apply(
            Gesture::Orbit {
                dx: 360.0 / DEG_PER_PIXEL,
                dy: 0.0,
            },
            512,
        );
        assert!((o.pose.azimuth - az).abs() < 1e-3);
    }

    #[test]
    fn zoom_scales_the_distance_and_never_reaches_the_target() {
        let mut o = orbit();
        o.apply(Gesture::Zoom { notches: 1.0 }, 512);
        assert!((o.pose.distance - 9.0).abs() < 1e-4);
        o.apply(Gesture::Zoom { notches: -1.0 }, 512);
        assert!((o.pose.distance - 10.0).abs() < 1e-4);
        o.apply(Gesture::Zoom { notches: 10_000.0 }, 512);
        assert!(o.pose.distance > 0.0 && o.camera().validate().is_ok());
    }

    #[test]
    fn panning_moves_the_target_in_the_view_plane_by_the_pixels_dragged() {
        let mut o = orbit();
        let before = o.camera();
        let forward = (before.target - before.eye).normalize();
        o.apply(Gesture::Pan { dx: 100.0, dy: 0.0 }, 500);
        let moved = o.pose.target;
        // In the view plane, and the eye moved with it.
        assert!(moved.dot(forward).abs() < 1e-4);
        let view_h = 2.0 * 10.0 * 20f32.to_radians().tan();
        assert!((moved.length() - 100.0 * view_h / 500.0).abs() < 1e-3);
        let after = o.camera();
        assert!(((after.eye - before.eye) - moved).length() < 1e-3);
        // Dragging right moves the scene right: the target goes left.
        let right = forward.cross(before.up).normalize();
        assert!(moved.dot(right) < 0.0);
    }

    #[test]
    fn an_explicit_eye_is_kept_until_the_first_gesture_and_reset_restores_it() {
        let p = Projection::Perspective { fovy_deg: 40.0 };
        let c = Camera {
            eye: Vec3::new(3.0, 4.0, 5.0),
            target: Vec3::ZERO,
            up: Vec3::Y,
            projection: p,
        };
        let mut o = OrbitCamera::new(c, None, 8.0);
        assert_eq!(o.camera().eye, c.eye);
        o.apply(Gesture::Orbit { dx: 0.0, dy: 0.0 }, 512);
        // The orbit made from the eye starts where the eye was.
        assert!((o.camera().eye - c.eye).length() < 1e-4);
        o.apply(Gesture::Zoom { notches: 2.0 }, 512);
        o.reset();
        assert_eq!(o.camera().eye, c.eye);
    }
}
