//! Screen rectangles of tiles: the pixels whose rays can enter a batch's
//! bricks, so a pass dispatches over them only.

use flexblock_partition::BrickLayout;
use flexblock_raytrace::{RayGenerator, VolumeGeometry};
use glam::Vec3;

/// Pixels `[x0, y0, x1, y1)` whose rays can meet the world box `lo..hi`:
/// the bounding rectangle of its corners' projections, one pixel wider on
/// every side; the whole image when a corner is not in front of a
/// perspective eye.
pub fn box_rect(rays: &RayGenerator, lo: Vec3, hi: Vec3) -> [u32; 4] {
    let (w, h) = (rays.width as f32, rays.height as f32);
    let full = [0, 0, rays.width, rays.height];
    let (r2, u2) = (rays.right.length_squared(), rays.up.length_squared());
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for i in 0..8 {
        let q = Vec3::new(
            if i & 1 == 0 { lo.x } else { hi.x },
            if i & 2 == 0 { lo.y } else { hi.y },
            if i & 4 == 0 { lo.z } else { hi.z },
        );
        let v = q - rays.eye;
        let z = if rays.perspective {
            v.dot(rays.forward)
        } else {
            1.0
        };
        if z <= 1e-6 * v.length().max(1e-30) {
            return full;
        }
        let sx = v.dot(rays.right) / (r2 * z);
        let sy = v.dot(rays.up) / (u2 * z);
        let px = (sx + 1.0) * 0.5 * w - 0.5;
        let py = (1.0 - sy) * 0.5 * h - 0.5;
        if !(px.is_finite() && py.is_finite()) {
            return full;
        }
        x0 = x0.min(px);
        x1 = x1.max(px);
        y0 = y0.min(py);
        y1 = y1.max(py);
    }
    let clamp = |v: f32, n: u32| v.clamp(0.0, n as f32) as u32;
    [
        clamp(x0.floor() - 1.0, rays.width),
        clamp(y0.floor() - 1.0, rays.height),
        clamp(x1.ceil() + 2.0, rays.width),
        clamp(y1.ceil() + 2.0, rays.height),
    ]
}

/// The world box of tile `t` (its owned region, clipped to the volume).
pub fn tile_world_box(
    layout: &BrickLayout,
    geometry: &VolumeGeometry,
    t: [u32; 3],
) -> (Vec3, Vec3) {
    let p = layout.tile as f32;
    let lo = Vec3::from(std::array::from_fn::<f32, 3, _>(|a| {
        (t[a] as f32 * p - 0.5).max(-0.5)
    }));
    let hi = Vec3::from(std::array::from_fn::<f32, 3, _>(|a| {
        ((t[a] + 1) as f32 * p - 0.5).min(layout.dims[a] as f32 - 0.5)
    }));
    (
        geometry.origin + lo * geometry.spacing,
        geometry.origin + hi * geometry.spacing,
    )
}

/// Union of rectangles (empty: `[w, h, 0, 0]`-like, zero area).
pub fn union(a: [u32; 4], b: [u32; 4]) -> [u32; 4] {
    if a[2] <= a[0] || a[3] <= a[1] {
        return b;
    }
    if b[2] <= b[0] || b[3] <= b[1] {
        return a;
    }
    [
        a[0].min(b[0]),
        a[1].min(b[1]),
        a[2].max(b[2]),
        a[3].max(b[3]),
    ]
}

/// Intersection of rectangles (`[0; 4]` when they do not overlap).
pub fn intersect(a: [u32; 4], b: [u32; 4]) -> [u32; 4] {
    let r = [
        a[0].max(b[0]),
        a[1].max(b[1]),
        a[2].min(b[2]),
        a[3].min(b[3]),
    ];
    if r[2] <= r[0] || r[3] <= r[1] {
        [0; 4]
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexblock_raytrace::{Camera, Projection};

    /// Every pixel whose ray (by the camera's own generator) meets the box
    /// lies in the rectangle.
    #[test]
    fn rect_holds_every_pixel_whose_ray_meets_the_box() {
        let (lo, hi) = (Vec3::new(-3.0, -1.0, 0.5), Vec3::new(2.0, 4.0, 3.0));
        for projection in [
            Projection::Perspective { fovy_deg: 40.0 },
            Projection::Orthographic { height: 20.0 },
        ] {
            let cam = Camera::orbit(Vec3::ZERO, 25.0, 35.0, 20.0, projection);
            let rays = cam.rays(64, 48).expect("rays");
            let r = box_rect(&rays, lo, hi);
            let aabb = flexblock_raytrace::Aabb { lo, hi };
            let mut inside = 0;
            for y in 0..48 {
                for x in 0..64 {
                    if aabb.clip(&rays.ray(x, y)).is_some_and(|(_, t1)| t1 >= 0.0) {
                        inside += 1;
                        assert!(
                            x >= r[0] && x < r[2] && y >= r[1] && y < r[3],
                            "{x},{y} outside {r:?}"
                        );
                    }
                }
            }
            assert!(inside > 0);
            assert!(
                ((r[2] - r[0]) * (r[3] - r[1])) < 64 * 48,
                "not the whole image: {r:?}"
            );
        }
    }
}
