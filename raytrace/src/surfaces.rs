//! Ray–surface geometry for the tracer: intersections with planes,
//! rectangles, spheres and boxes; mirror reflection; refraction with total
//! internal reflection; and the offset rule for rays that leave a surface.
//!
//! Offset rule (no self-shadowing acne at any scale): a ray leaving a
//! surface at `p` starts at `p + ε·n`, where `n` is the surface normal
//! turned to the side the new ray travels into and
//! `ε = 2⁻¹⁶ · max(|p|∞, scene extent)` — relative to the scene's size and
//! to the magnitude of `p` (float spacing grows with it), so the same rule
//! works for scenes of size 10⁻³ and 10⁵ alike. (An absolute floor such as
//! `max(1, |p|)` was tried first: it is 1.5% of a 10⁻³-sized sphere.)

use crate::Ray;
use glam::Vec3;

/// A hit: ray parameter and the geometric normal (unit, facing the ray).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub t: f32,
    pub normal: Vec3,
}

/// The offset length at point `p` in a scene of size `extent`.
pub fn epsilon_at(p: Vec3, extent: f32) -> f32 {
    p.abs().max_element().max(extent) * (1.0 / 65536.0)
}

/// A ray leaving a surface at `p` (normal `n`) in direction `dir`, in a
/// scene of size `extent`.
pub fn leave(p: Vec3, n: Vec3, dir: Vec3, extent: f32) -> Ray {
    let side = if dir.dot(n) >= 0.0 { n } else { -n };
    Ray {
        origin: p + side * epsilon_at(p, extent),
        dir,
    }
}

fn facing(n: Vec3, d: Vec3) -> Vec3 {
    if n.dot(d) > 0.0 {
        -n
    } else {
        n
    }
}

/// Nearest hit with the plane through `point` with unit `normal`, beyond `tmin`.
pub fn plane(ray: &Ray, point: Vec3, normal: Vec3, tmin: f32) -> Option<Hit> {
    let denom = normal.dot(ray.dir);
    if denom == 0.0 {
        return None; // parallel (grazing along the plane counts as a miss)
    }
    let t = (point - ray.origin).dot(normal) / denom;
    (t > tmin && t.is_finite()).then(|| Hit {
        t,
        normal: facing(normal, ray.dir),
    })
}

/// Hit with the rectangle `corner + a·u + b·v`, `a, b ∈ [0, 1]`.
pub fn rectangle(ray: &Ray, corner: Vec3, u: Vec3, v: Vec3, tmin: f32) -> Option<Hit> {
    let n = u.cross(v).normalize_or_zero();
    let h = plane(ray, corner, n, tmin)?;
    let q = ray.origin + h.t * ray.dir - corner;
    let (a, b) = (q.dot(u) / u.length_squared(), q.dot(v) / v.length_squared());
    ((0.0..=1.0).contains(&a) && (0.0..=1.0).contains(&b)).then_some(h)
}

/// Nearest hit with a sphere beyond `tmin` (from outside or inside), with
/// the numerically stable quadratic: the discriminant from the ray's
/// perpendicular offset to the centre (not a difference of large squares),
/// and the near root as `c/q`.
pub fn sphere(ray: &Ray, center: Vec3, radius: f32, tmin: f32) -> Option<Hit> {
    let oc = ray.origin - center;
    let b = oc.dot(ray.dir);
    let perp = oc - b * ray.dir;
    let disc = radius * radius - perp.length_squared();
    if disc < 0.0 {
        return None;
    }
    let c = oc.length_squared() - radius * radius;
    let sq = disc.sqrt();
    let q = -(b + if b >= 0.0 { sq } else { -sq });
    let (mut t0, mut t1) = if q != 0.0 {
        (q, c / q)
    } else {
        (-b - sq, -b + sq)
    };
    if t0 > t1 {
        std::mem::swap(&mut t0, &mut t1);
    }
    let t = if t0 > tmin {
        t0
    } else if t1 > tmin {
        t1
    } else {
        return None;
    };
    let n = (ray.origin + t * ray.dir - center) / radius;
    Some(Hit {
        t,
        normal: facing(n.normalize_or_zero(), ray.dir),
    })
}

/// Nearest hit with the axis-aligned box `[min, max]` beyond `tmin`.
pub fn aabb(ray: &Ray, min: Vec3, max: Vec3, tmin: f32) -> Option<Hit> {
    let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
    let (mut a0, mut a1) = (0usize, 0usize);
    for a in 0..3 {
        let (o, d) = (ray.origin[a], ray.dir[a]);
        if d == 0.0 {
            if o < min[a] || o > max[a] {
                return None;
            }
            continue;
        }
        let (ta, tb) = ((min[a] - o) / d, (max[a] - o) / d);
        let (lo, hi) = (ta.min(tb), ta.max(tb));
        if lo > t0 {
            t0 = lo;
            a0 = a;
        }
        if hi < t1 {
            t1 = hi;
            a1 = a;
        }
    }
    if t0 > t1 {
        return None;
    }
    let (t, axis) = if t0 > tmin {
        (t0, a0)
    } else if t1 > tmin {
        (t1, a1)
    } else {
        return None;
    };
    let mut n = Vec3::ZERO;
    n[axis] = 1.0;
    Some(Hit {
        t,
        normal: facing(n, ray.dir),
    })
}

/// Mirror direction of `d` about unit normal `n`.
pub fn reflect(d: Vec3, n: Vec3) -> Vec3 {
    d - 2.0 * d.dot(n) * n
}

/// Refracted direction of unit `d` through a surface with unit normal `n`
/// facing the incoming ray, from index `n1` to `n2`; `None` on total
/// internal reflection.
pub fn refract(d: Vec3, n: Vec3, n1: f32, n2: f32) -> Option<Vec3> {
    let eta = n1 / n2;
    let cos_i = (-d.dot(n)).clamp(-1.0, 1.0);
    let sin2_t = eta * eta * (1.0 - cos_i * cos_i);
    if sin2_t > 1.0 {
        return None;
    }
    let cos_t = (1.0 - sin2_t).sqrt();
    Some((eta * d + (eta * cos_i - cos_t) * n).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_self_shadowing_at_large_and_small_scales() {
        for scale in [1e-3f32, 1.0, 1e3, 1e5] {
            let c = Vec3::new(0.3, -0.2, 0.7) * scale;
            let r = 0.5 * scale;
            // Points all over the sphere; shadow rays towards lights on the lit side.
            for k in 0..200 {
                let a = k as f32 * 0.618 * std::f32::consts::TAU;
                let z = 1.0 - 2.0 * (k as f32 + 0.5) / 200.0;
                let n = Vec3::new(
                    (1.0 - z * z).sqrt() * a.cos(),
                    (1.0 - z * z).sqrt() * a.sin(),
                    z,
                );
                let p = c + r * n;
                let to_light = (n + Vec3::new(0.1, 0.2, -0.1)).normalize();
                if to_light.dot(n) <= 0.0 {
                    continue;
                }
                let ray = leave(p, n, to_light, scale);
                assert!(
                    sphere(&ray, c, r, 0.0).is_none(),
                    "scale {scale}: shadow ray re-hits its own sphere at {p:?}"
                );
                // A reflected ray leaves too; a refracted ray goes inside and finds the far side.
                let inward = leave(p, n, -n, scale);
                let far = sphere(&inward, c, r, 0.0).expect("the far side");
                assert!(
                    (far.t - 2.0 * r).abs() < 1e-3 * r,
                    "scale {scale}: chord {} vs {}",
                    far.t,
                    2.0 * r
                );
            }
        }
    }

    #[test]
    fn total_internal_reflection_and_energy() {
        let n = Vec3::Y;
        // From glass (1.5) to air (1.0): critical angle asin(1/1.5) ≈ 41.8°.
        let steep = Vec3::new(30f32.to_radians().sin(), -30f32.to_radians().cos(), 0.0);
        let shallow = Vec3::new(50f32.to_radians().sin(), -50f32.to_radians().cos(), 0.0);
        assert!(refract(steep, n, 1.5, 1.0).is_some());
        assert!(
            refract(shallow, n, 1.5, 1.0).is_none(),
            "beyond the critical angle"
        );
        // Snell: n1 sin θ1 = n2 sin θ2.
        let t = refract(steep, n, 1.0, 1.33).expect("into water");
        assert!((1.0 * steep.x - 1.33 * t.x).abs() < 1e-5);
        // Normal incidence passes straight; reflection keeps unit length.
        assert!((refract(-Vec3::Y, n, 1.0, 1.5).expect("normal") + Vec3::Y).length() < 1e-6);
        assert!((reflect(shallow, n).length() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn grazing_incidence_on_planes_and_spheres() {
        let r = Ray {
            origin: Vec3::new(-5.0, 1.0, 0.0),
            dir: Vec3::X,
        };
        // Along the plane y = 1: parallel, a miss, never NaN.
        assert!(plane(&r, Vec3::Y, Vec3::Y, 0.0).is_none());
        // Tangent to the unit sphere at (0, 1, 0): one touching hit, finite.
        let h = sphere(&r, Vec3::ZERO, 1.0, 0.0).expect("tangent");
        assert!((h.t - 5.0).abs() < 1e-3 && h.normal.is_finite());
        // Just above: a miss.
        let above = Ray {
            origin: Vec3::new(-5.0, 1.0 + 1e-4, 0.0),
            dir: Vec3::X,
        };
        assert!(sphere(&above, Vec3::ZERO, 1.0, 0.0).is_none());
        // Far away, small sphere: the stable quadratic keeps precision.
        let far = Ray {
            origin: Vec3::new(0.0, 0.0, -1e5),
            dir: Vec3::Z,
        };
        let h = sphere(&far, Vec3::ZERO, 1.0, 0.0).expect("far");
        assert!((h.t - (1e5 - 1.0)).abs() < 0.02, "{}", h.t);
    }

    #[test]
    fn boxes_and_rectangles() {
        let r = Ray {
            origin: Vec3::new(0.5, 0.5, -3.0),
            dir: Vec3::Z,
        };
        let h = aabb(&r, Vec3::ZERO, Vec3::ONE, 0.0).expect("box");
        assert_eq!((h.t, h.normal), (3.0, -Vec3::Z));
        let inside = Ray {
            origin: Vec3::splat(0.5),
            dir: Vec3::X,
        };
        assert_eq!(
            aabb(&inside, Vec3::ZERO, Vec3::ONE, 0.0).map(|h| h.t),
            Some(0.5)
        );
        assert!(rectangle(&r, Vec3::new(0.0, 0.0, 2.0), Vec3::X, Vec3::Y, 0.0).is_some());
        let miss = Ray {
            origin: Vec3::new(1.5, 0.5, -3.0),
            dir: Vec3::Z,
        };
        assert!(rectangle(&miss, Vec3::new(0.0, 0.0, 2.0), Vec3::X, Vec3::Y, 0.0).is_none());
    }
}
