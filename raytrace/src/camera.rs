//! Cameras: pixels to rays, for the CPU tracer and (through
//! [`RayGenerator`]'s plain vectors) the GPU passes.

use crate::{Error, Ray, Result};
use glam::Vec3;
use serde::{Deserialize, Serialize};

/// How the image plane maps to rays.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "kind")]
pub enum Projection {
    /// Parallel rays; `height` is the world-space height of the view.
    Orthographic { height: f32 },
    /// Rays from the eye; `fovy_deg` is the vertical field of view.
    Perspective { fovy_deg: f32 },
}

/// A look-at camera.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub eye: Vec3,
    pub target: Vec3,
    pub up: Vec3,
    pub projection: Projection,
}

/// Everything needed to make the ray of any pixel of a `width × height`
/// image. For pixel `(px, py)` (row 0 at the top) let
/// `sx = 2(px + ½)/width − 1` and `sy = 1 − 2(py + ½)/height`; then
/// perspective rays start at `eye` with direction
/// `normalize(forward + sx·right + sy·up)`, and orthographic rays start at
/// `eye + sx·right + sy·up` with direction `forward`. `t = 0` is the eye or
/// the eye plane (the near plane of docs/algorithms.md §9).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayGenerator {
    pub eye: Vec3,
    pub forward: Vec3,
    /// Half-width of the image plane (at distance 1 for perspective).
    pub right: Vec3,
    /// Half-height of the image plane (at distance 1 for perspective).
    pub up: Vec3,
    pub perspective: bool,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// A camera on a sphere of `distance` around `center`: `azimuth_deg`
    /// turns about +y from the +z axis, `elevation_deg` lifts toward +y. The
    /// up vector is the orbit's local north, so it is never parallel to the
    /// view, even at the poles.
    pub fn orbit(
        center: Vec3,
        distance: f32,
        azimuth_deg: f32,
        elevation_deg: f32,
        projection: Projection,
    ) -> Self {
        let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
        let dir = Vec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos());
        let north = Vec3::new(-el.sin() * az.sin(), el.cos(), -el.sin() * az.cos());
        Camera {
            eye: center + distance * dir,
            target: center,
            up: north,
            projection,
        }
    }

    /// Checks the camera can make rays: finite vectors, eye ≠ target, `up`
    /// not parallel to the view, positive view size.
    pub fn validate(&self) -> Result<()> {
        let finite = self.eye.is_finite() && self.target.is_finite() && self.up.is_finite();
        if !finite {
            return Err(Error::invalid(
                "camera",
                "eye, target and up must be finite",
            ));
        }
        let f = self.target - self.eye;
        if f.length() <= f32::EPSILON * self.eye.length().max(1.0) {
            return Err(Error::invalid("camera", "eye and target coincide"));
        }
        if f.normalize().cross(self.up).length() < 1e-6 {
            return Err(Error::invalid(
                "camera",
                "up is parallel to the view direction",
            ));
        }
        match self.projection {
            Projection::Orthographic { height } if !(height.is_finite() && height > 0.0) => {
                Err(Error::invalid("camera", "orthographic height must be > 0"))
            }
            Projection::Perspective { fovy_deg } if !(fovy_deg > 0.0 && fovy_deg < 179.0) => Err(
                Error::invalid("camera", "field of view must be in (0, 179) degrees"),
            ),
            _ => Ok(()),
        }
    }

    /// The ray generator for a `width × height` image.
    pub fn rays(&self, width: u32, height: u32) -> Result<RayGenerator> {
        self.validate()?;
        if width == 0 || height == 0 {
            return Err(Error::invalid(
                "image size",
                "width and height must be at least 1",
            ));
        }
        let forward = (self.target - self.eye).normalize();
        let r = forward.cross(self.up).normalize();
        let u = r.cross(forward);
        let aspect = width as f32 / height as f32;
        let (half_h, perspective) = match self.projection {
            Projection::Orthographic { height } => (0.5 * height, false),
            Projection::Perspective { fovy_deg } => ((0.5 * fovy_deg.to_radians()).tan(), true),
        };
        Ok(RayGenerator {
            eye: self.eye,
            forward,
            right: r * (half_h * aspect),
            up: u * half_h,
            perspective,
            width,
            height,
        })
    }

    /// One line describing the camera, for image metadata.
    pub fn describe(&self) -> String {
        let p = match self.projection {
            Projection::Orthographic { height } => format!("orthographic height={height}"),
            Projection::Perspective { fovy_deg } => format!("perspective fovy={fovy_deg}"),
        };
        let v = |v: Vec3| format!("{},{},{}", v.x, v.y, v.z);
        format!(
            "{p} eye={} target={} up={}",
            v(self.eye),
            v(self.target),
            v(self.up)
        )
    }
}

impl RayGenerator {
    /// The ray through the centre of pixel `(px, py)`.
    pub fn ray(&self, px: u32, py: u32) -> Ray {
        let sx = 2.0 * (px as f32 + 0.5) / self.width as f32 - 1.0;
        let sy = 1.0 - 2.0 * (py as f32 + 0.5) / self.height as f32;
        if self.perspective {
            Ray {
                origin: self.eye,
                dir: (self.forward + sx * self.right + sy * self.up).normalize(),
            }
        } else {
            Ray {
                origin: self.eye + sx * self.right + sy * self.up,
                dir: self.forward,
            }
        }
    }

    /// Where the world point `p` falls on the image, in pixels (`(0, 0)`
    /// the top-left corner; a pixel's centre at `+0.5`): the inverse of
    /// [`ray`](Self::ray). `None` for a point behind a perspective eye.
    pub fn project(&self, p: Vec3) -> Option<(f32, f32)> {
        let d = p - self.eye;
        let (mut sx, mut sy) = (
            d.dot(self.right) / self.right.length_squared(),
            d.dot(self.up) / self.up.length_squared(),
        );
        if self.perspective {
            let z = d.dot(self.forward);
            if z <= 0.0 {
                return None;
            }
            sx /= z;
            sy /= z;
        }
        Some((
            0.5 * (sx + 1.0) * self.width as f32,
            0.5 * (1.0 - sy) * self.height as f32,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_ray() {
        for projection in [
            Projection::Perspective { fovy_deg: 40.0 },
            Projection::Orthographic { height: 7.0 },
        ] {
            let cam = Camera {
                eye: Vec3::new(3.0, 4.0, 10.0),
                target: Vec3::new(0.5, 0.0, -1.0),
                up: Vec3::Y,
                projection,
            };
            let g = cam.rays(64, 48).expect("rays");
            for (px, py) in [(0, 0), (10, 40), (63, 47)] {
                let r = g.ray(px, py);
                let (x, y) = g.project(r.origin + 5.0 * r.dir).expect("in front");
                assert!((x - px as f32 - 0.5).abs() < 1e-3 && (y - py as f32 - 0.5).abs() < 1e-3);
            }
        }
    }

    #[test]
    fn axis_aligned_ortho_has_exact_zero_components() {
        let cam = Camera {
            eye: Vec3::new(0.0, 0.0, 10.0),
            target: Vec3::ZERO,
            up: Vec3::Y,
            projection: Projection::Orthographic { height: 2.0 },
        };
        let g = cam.rays(4, 2).expect("rays");
        let r = g.ray(0, 0);
        assert_eq!(r.dir, Vec3::new(0.0, 0.0, -1.0));
        assert_eq!(r.origin, Vec3::new(-1.5, 0.5, 10.0));
    }

    #[test]
    fn perspective_centre_ray_looks_at_target() {
        let cam = Camera::orbit(
            Vec3::ONE,
            5.0,
            30.0,
            20.0,
            Projection::Perspective { fovy_deg: 40.0 },
        );
        let g = cam.rays(3, 3).expect("rays");
        let r = g.ray(1, 1);
        let to_target = (Vec3::ONE - r.origin).normalize();
        assert!((r.dir - to_target).length() < 1e-5);
    }

    #[test]
    fn orbit_works_at_the_poles() {
        for el in [90.0, -90.0, 89.999] {
            let cam = Camera::orbit(
                Vec3::ZERO,
                3.0,
                40.0,
                el,
                Projection::Orthographic { height: 1.0 },
            );
            assert!(cam.rays(4, 4).is_ok(), "elevation {el}");
        }
    }

    #[test]
    fn degenerate_cameras_are_errors() {
        let mut cam = Camera::orbit(
            Vec3::ZERO,
            2.0,
            0.0,
            0.0,
            Projection::Perspective { fovy_deg: 40.0 },
        );
        cam.up = cam.target - cam.eye;
        assert!(cam.rays(8, 8).is_err());
        cam.up = Vec3::Y;
        cam.target = cam.eye;
        assert!(cam.rays(8, 8).is_err());
        let ok = Camera::orbit(
            Vec3::ZERO,
            2.0,
            0.0,
            0.0,
            Projection::Orthographic { height: 1.0 },
        );
        assert!(ok.rays(0, 8).is_err());
    }
}
