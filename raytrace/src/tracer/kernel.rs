//! What happens to one ray in one place — the work a resident cell does.
//! Both tracers ([`super::QueueTracer`] and [`super::trace_recursive`])
//! call these functions; they differ only in the order they run rays in.
//!
//! A stretch of marching takes the ray's samples up to an end parameter,
//! compositing front to back (docs/algorithms.md §9) over every volume whose
//! box holds the sample, in volume order. It stops early at a declared
//! iso-surface crossing or when the ray is opaque enough. At a surface the
//! ray finishes and spawns what the effect set allows: shadow rays towards
//! shadow-casting lights (carrying the contribution they would add),
//! a reflection ray, a refraction ray (or, on total internal reflection, a
//! stronger reflection ray), each only within the depth limit and above the
//! throughput cut-off.

use super::ray::{child_id, sample_t, RayCounts, RayKind, TraceRay};
use super::skip::{pass_empty, skip_empty};
use crate::cells::{CellGrid, Place};
use crate::surfaces::{leave, reflect, refract};
use crate::world::World;
use crate::Ray;
use glam::Vec3;

/// What one batch of ray work produced.
#[derive(Debug, Default)]
pub struct Out {
    /// Rays that go on, with the place they go to.
    pub next: Vec<(Place, TraceRay)>,
    /// `(pixel, [r, g, b, a])` to add to the image.
    pub deposits: Vec<(u32, [f32; 4])>,
    pub created: RayCounts,
    pub finished: RayCounts,
    /// Ids of rays created and finished, when auditing.
    pub audit: Option<(Vec<u64>, Vec<u64>)>,
}

impl Out {
    /// An empty output; `audit` records ray ids.
    pub fn new(audit: bool) -> Self {
        Self {
            audit: audit.then(Default::default),
            ..Default::default()
        }
    }

    /// Counts (and, when auditing, records) a ray just made.
    pub fn created(&mut self, r: &TraceRay) {
        self.created.add(r.kind);
        if let Some(a) = &mut self.audit {
            a.0.push(r.id);
        }
    }
}

/// What a frame has gathered from batch outputs: the image's pixels, ray
/// counts and audit ids. Both tracers add their outputs up here.
#[derive(Debug)]
pub struct Tally {
    pub pixels: Vec<[f32; 4]>,
    pub created: RayCounts,
    pub finished: RayCounts,
    pub audit: Option<(Vec<u64>, Vec<u64>)>,
}

impl Tally {
    /// Empty, for `pixels` pixels; `audit` records ray ids.
    pub fn new(pixels: usize, audit: bool) -> Self {
        Self {
            pixels: vec![[0.0; 4]; pixels],
            created: RayCounts::default(),
            finished: RayCounts::default(),
            audit: audit.then(Default::default),
        }
    }

    /// Adds `o`'s deposits, counts and ids; returns the rays that go on.
    pub fn absorb(&mut self, o: Out) -> Vec<(Place, TraceRay)> {
        for (pixel, d) in o.deposits {
            let px = &mut self.pixels[pixel as usize];
            for c in 0..4 {
                px[c] += d[c];
            }
        }
        self.created.merge(&o.created);
        self.finished.merge(&o.finished);
        if let (Some(a), Some(b)) = (&mut self.audit, o.audit) {
            a.0.extend(b.0);
            a.1.extend(b.1);
        }
        o.next
    }
}

/// How a stretch of marching ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum March {
    /// All samples before the end were taken.
    Reached,
    /// The ray crossed volume `vol`'s iso-surface at `t`, value rising
    /// along the ray when `entering`.
    Iso { vol: usize, t: f32, entering: bool },
    /// Opaque enough: early ray termination.
    Terminated,
}

/// Takes the ray's samples with `k·Δs < end`. In a volume that opts into
/// volume shadows, a sample keeps only its ambient share and sends the rest
/// towards each shadow-casting light on a shadow ray from the sample: one
/// shadow ray per light per visible sample, which is why it is opt-in.
pub fn march(world: &World, grid: &CellGrid, r: &mut TraceRay, end: f32, out: &mut Out) -> March {
    let step = world.step;
    let shadow = r.kind == RayKind::Shadow;
    loop {
        let t = sample_t(r.next_k, step);
        if t >= end {
            return March::Reached;
        }
        r.next_k += 1;
        let p = r.ray.origin + t * r.ray.dir;
        let mut visible = false;
        for (i, v) in world.volumes.iter().enumerate() {
            if !v.keeps(p) {
                r.prev[i] = f32::NAN;
                continue;
            }
            let s = &v.settings;
            let settings = if shadow { &v.unshaded } else { s };
            let Some(c) = v
                .data
                .classify(p, r.ray.dir, &v.tf, settings, s.step / s.step_ref)
            else {
                r.prev[i] = f32::NAN;
                continue;
            };
            if let Some((iso, _)) = v.iso.filter(|_| !shadow) {
                let before = r.prev[i];
                r.prev[i] = c.value;
                if !before.is_nan() && (before < iso) != (c.value < iso) {
                    let f = ((iso - before) / (c.value - before)).clamp(0.0, 1.0);
                    return March::Iso {
                        vol: i,
                        t: t - step + f * step,
                        entering: c.value > before,
                    };
                }
            }
            if c.alpha <= 0.0 {
                continue;
            }
            visible = true;
            let w = (1.0 - r.alpha) * c.alpha;
            if !shadow {
                let emitted = w * Vec3::from(c.rgb);
                if v.volume_shadows {
                    sample_shadows(world, grid, r, p, emitted, out);
                } else {
                    r.color += emitted;
                }
            }
            r.alpha += w;
        }
        if r.alpha >= r.alpha_stop {
            return March::Terminated;
        }
        // A visible sample lies in a block that is not empty: no skip to try.
        if world.skip_empty && !visible {
            skip_empty(world, r, t, p, end);
        }
    }
}

/// Where a ray in cell `c` leaves it: the end of its samples there
/// (`box_out` when it leaves the volume box), the exit parameter and point,
/// and the place it goes to — one [`CellGrid::step`] of the walk.
pub(super) fn leave_cell(grid: &CellGrid, r: &TraceRay, c: u32) -> (f32, f32, Vec3, Place) {
    let (t_exit, p_next, next) = grid.step(c, r.at, r.t_at, r.ray.dir);
    let seg = if next == Place::Outside {
        r.box_out
    } else {
        t_exit.min(r.box_out)
    };
    (seg, t_exit, p_next, next)
}

/// A volume sample's light with volume shadows. The sample's colour is
/// split, per channel, in proportion to the ambient term and each light's
/// colour; the ambient share stays on the ray, each shadow-casting light's
/// share goes on a shadow ray from the sample and arrives attenuated by
/// what lies between. Unoccluded, the shares add up to the colour the
/// sample has without volume shadows, so shadows only ever take light away.
/// The shadow ray starts one step from the sample: the sample it comes from
/// is not in its own way.
fn sample_shadows(
    world: &World,
    grid: &CellGrid,
    r: &mut TraceRay,
    p: Vec3,
    emitted: Vec3,
    out: &mut Out,
) {
    let ambient = Vec3::splat(world.scene.image.ambient);
    let total = world.lights.iter().fold(ambient, |acc, l| acc + l.color());
    // Channels no light reaches keep their colour (nothing to split).
    let dark = total.cmple(Vec3::ZERO);
    let split = Vec3::select(dark, Vec3::ZERO, emitted / total);
    r.color += Vec3::select(dark, emitted, split * ambient);
    for (j, light) in world.lights.iter().enumerate() {
        let share = split * light.color();
        let contrib = r.weight * share;
        if !light.casts_shadows() || contrib.max_element() <= 0.0 {
            r.color += share;
            continue;
        }
        let (l, dist) = light.towards(p);
        let ray = Ray { origin: p, dir: l };
        let geo = world.transmission(&ray, dist);
        // One id per (sample, light): any number of lights and samples.
        let id = child_id(child_id(r.id, VOLUME_SHADOW_SALT | r.next_k), j as u64);
        let (place, mut child) = TraceRay::new(
            world,
            grid,
            ray,
            RayKind::Shadow,
            r.depth,
            r.pixel,
            id,
            contrib * geo,
            dist,
        );
        let place = if child.next_k == 0 {
            child.next_k = 1; // not the sample it comes from
            pass_empty(world, grid, &mut child, place)
        } else {
            place
        };
        child.tag = r.tag;
        out.created(&child);
        if geo <= 0.0 {
            finish(world, &child, false, false, out);
        } else {
            out.next.push((place, child));
        }
    }
}

/// Sets volume-sample shadow rays' ids apart from surface children, which
/// count from 0.
const VOLUME_SHADOW_SALT: u64 = 1 << 63;

/// Closed-box test with a tolerance of 10⁻⁵ of the box size, so samples a
/// rounding error outside the box still count.
impl crate::world::SceneVolume {
    /// The volume takes a sample at `p`: inside its tolerant box and kept
    /// by its clip (`clip_box`, `clip_plane`). Empty-space skipping asks
    /// the box alone ([`inside`]): clipped samples are only left out.
    pub(crate) fn keeps(&self, p: Vec3) -> bool {
        inside(&self.bounds, p) && self.settings.clip.keeps(p)
    }
}

pub(super) fn inside(b: &crate::Aabb, p: Vec3) -> bool {
    let t = tolerant(b);
    p.cmpge(t.lo).all() && p.cmple(t.hi).all()
}

/// `b` grown by the tolerance [`inside`] allows.
pub(super) fn tolerant(b: &crate::Aabb) -> crate::Aabb {
    let tol = 1e-5 * (b.hi - b.lo).max_element();
    crate::Aabb {
        lo: b.lo - tol,
        hi: b.hi + tol,
    }
}

/// The ray is done: adds what it carries to its pixel.
pub fn finish(world: &World, r: &TraceRay, escaped: bool, surface: bool, out: &mut Out) {
    out.finished.add(r.kind);
    if let Some(a) = &mut out.audit {
        a.1.push(r.id);
    }
    let transmit = 1.0 - r.alpha;
    let rgb = match r.kind {
        RayKind::Shadow => {
            if escaped {
                r.weight * transmit
            } else {
                Vec3::ZERO
            }
        }
        _ => {
            let mut c = r.weight * r.color;
            if escaped {
                c += r.weight * transmit * Vec3::from(world.scene.image.background);
            }
            c
        }
    };
    let a = if r.kind == RayKind::Eye {
        if surface {
            1.0
        } else {
            r.alpha
        }
    } else {
        0.0
    };
    if rgb != Vec3::ZERO || a != 0.0 {
        out.deposits.push((r.pixel, [rgb.x, rgb.y, rgb.z, a]));
    }
}

/// A surface point: where, the unit normal facing the incoming ray, the
/// material, and the indices of refraction either side.
struct Surface {
    p: Vec3,
    n: Vec3,
    material: usize,
    n1: f32,
    n2: f32,
}

/// The ray ends on a surface: finish it and spawn its secondary rays.
fn shade(world: &World, grid: &CellGrid, r: &TraceRay, s: &Surface, out: &mut Out) {
    finish(world, r, false, true, out);
    let m = world.material(s.material);
    let e = world.effects;
    let img = &world.scene.image;
    let w = r.weight * (1.0 - r.alpha);
    let local = (1.0 - m.reflect - m.transmit).max(0.0);
    let diffuse = Vec3::from(m.diffuse);
    let mut direct = w * local * img.ambient * diffuse;
    let mut k = 0u64;
    let mut spawn = |out: &mut Out, ray: Ray, kind: RayKind, depth: u8, weight: Vec3, dist: f32| {
        let (place, mut child) = TraceRay::new(
            world,
            grid,
            ray,
            kind,
            depth,
            r.pixel,
            child_id(r.id, k),
            weight,
            dist,
        );
        k += 1;
        child.tag = r.tag;
        out.created(&child);
        (place, child)
    };
    if local > 0.0 {
        for light in &world.lights {
            let (l, dist) = light.towards(s.p);
            let ndl = s.n.dot(l);
            if ndl <= 0.0 {
                continue;
            }
            let h = (l - r.ray.dir).normalize_or_zero();
            let spec = m.specular * s.n.dot(h).max(0.0).powf(m.shininess);
            let c = w * local * (diffuse * ndl + Vec3::splat(spec)) * light.color();
            if c.max_element() <= 0.0 {
                continue;
            }
            if !(e.shadows && light.casts_shadows()) {
                direct += c;
                continue;
            }
            let ray = leave(s.p, s.n, l, world.extent);
            let dist = if dist.is_finite() {
                (s.p + l * dist - ray.origin).length()
            } else {
                dist
            };
            let geo = world.transmission(&ray, dist);
            let (place, child) = spawn(out, ray, RayKind::Shadow, r.depth, c * geo, dist);
            if geo <= 0.0 {
                // Occluded by opaque geometry: done before it moves.
                finish(world, &child, false, false, out);
            } else {
                out.next.push((place, child));
            }
        }
    }
    if direct != Vec3::ZERO {
        out.deposits
            .push((r.pixel, [direct.x, direct.y, direct.z, 0.0]));
    }
    if u32::from(r.depth) >= img.max_depth {
        return;
    }
    let d = r.ray.dir;
    let mut w_reflect = w * m.reflect;
    if m.transmit > 0.0 && e.refraction {
        match refract(d, s.n, s.n1, s.n2) {
            Some(t) => {
                let wt = w * m.transmit;
                if wt.max_element() >= img.throughput_cutoff {
                    let ray = leave(s.p, s.n, t, world.extent);
                    let c = spawn(out, ray, RayKind::Refraction, r.depth + 1, wt, 0.0);
                    out.next.push(c);
                }
            }
            // Total internal reflection: the transmitted share reflects.
            None => w_reflect += w * m.transmit,
        }
    }
    let wr = w_reflect.max_element();
    if e.reflection && wr > 0.0 && wr >= img.throughput_cutoff {
        let ray = leave(s.p, s.n, reflect(d, s.n), world.extent);
        let c = spawn(out, ray, RayKind::Reflection, r.depth + 1, w_reflect, 0.0);
        out.next.push(c);
    }
}

/// Settles a ray after a stretch of marching to `end`: finishes it (and
/// spawns at a surface) or says it goes on. `reached_end` says the ray's
/// `t_end` lies within the stretch.
pub fn settle(
    world: &World,
    grid: &CellGrid,
    r: &TraceRay,
    m: March,
    reached_end: bool,
    out: &mut Out,
) -> bool {
    match m {
        March::Terminated => {
            finish(world, r, false, false, out);
            true
        }
        March::Iso { vol, t, entering } => {
            let v = &world.volumes[vol];
            let p = r.ray.origin + t * r.ray.dir;
            let g = v.data.gradient(v.data.geometry().to_voxel(p));
            let n = if g.length() > 0.0 && g.is_finite() {
                let n = g.normalize();
                if n.dot(r.ray.dir) > 0.0 {
                    -n
                } else {
                    n
                }
            } else {
                -r.ray.dir
            };
            let material = v.iso.map_or(0, |x| x.1);
            let ior = world.material(material).ior;
            let (n1, n2) = if entering { (1.0, ior) } else { (ior, 1.0) };
            shade(
                world,
                grid,
                r,
                &Surface {
                    p,
                    n,
                    material,
                    n1,
                    n2,
                },
                out,
            );
            true
        }
        March::Reached if reached_end => {
            if r.kind == RayKind::Shadow || r.hit == u32::MAX {
                finish(world, r, true, false, out);
                return true;
            }
            let o = &world.objects[r.hit as usize];
            let p = r.ray.origin + r.t_end * r.ray.dir;
            let ior = world.material(o.material).ior;
            let (n1, n2) = if !o.shape.is_closed() {
                (1.0, 1.0)
            } else if o.shape.contains(r.ray.origin) {
                (ior, 1.0)
            } else {
                (1.0, ior)
            };
            let s = Surface {
                p,
                n: r.hit_normal,
                material: o.material,
                n1,
                n2,
            };
            shade(world, grid, r, &s, out);
            true
        }
        March::Reached => false,
    }
}

/// Runs `r` in `place` until it leaves for another place (pushed to
/// `out.next`) or finishes.
pub fn advance(world: &World, grid: &CellGrid, mut r: TraceRay, place: Place, out: &mut Out) {
    match place {
        Place::Cell(c) => {
            let (seg, t_exit, p_next, next) = leave_cell(grid, &r, c);
            let reached = r.t_end <= seg;
            let end = seg.min(r.t_end);
            let m = march(world, grid, &mut r, end, out);
            if settle(world, grid, &r, m, reached, out) {
                return;
            }
            r.at = p_next;
            r.t_at = t_exit;
            let next = pass_empty(world, grid, &mut r, next);
            out.next.push((next, r));
        }
        Place::Outside => {
            if !r.entered && r.box_in < r.t_end {
                r.entered = true;
                if let Some((t0, _, p)) = grid.entry(&r.ray) {
                    if let Place::Cell(c) = grid.place(p, r.ray.dir) {
                        r.at = p;
                        r.t_at = t0;
                        let next = pass_empty(world, grid, &mut r, Place::Cell(c));
                        out.next.push((next, r));
                        return;
                    }
                }
            }
            // No volume ahead: the surface, the light, or away.
            let reached = r.t_end.is_finite();
            let m = March::Reached;
            if !settle(world, grid, &r, m, reached, out) {
                finish(world, &r, true, false, out);
            }
        }
    }
}

/// Runs `r` to its end in one go (no cells), pushing spawned rays to
/// `out.next` — the direct reference's step.
pub fn run_whole(world: &World, grid: &CellGrid, mut r: TraceRay, out: &mut Out) {
    let end = r.box_out.min(r.t_end);
    let m = if r.box_in <= r.box_out {
        march(world, grid, &mut r, end, out)
    } else {
        March::Reached
    };
    let reached = r.t_end.is_finite();
    if !settle(world, grid, &r, m, reached, out) {
        finish(world, &r, true, false, out);
    }
}
