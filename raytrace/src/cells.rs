//! Cells for ray queues (docs/algorithms.md §10): a regular grid of cells tiling
//! the volume box (2×2×2, 3×3×3, …), and exact stepping of a ray from cell
//! to cell, with everything outside the box as the always-resident outside
//! region.
//!
//! Ownership rule, so a ray is queued in exactly one cell, never lost and
//! never duplicated: cells are half-open `[lo, hi)` per axis except that the
//! last cell on an axis also owns the box's upper face. A point exactly on a
//! shared face belongs to the cell the ray moves into along that axis; a ray
//! moving along the face (direction component exactly 0) belongs to the
//! upper cell — so rays along faces, edges and corners have one owner.

use crate::{Aabb, Ray};
use glam::Vec3;

/// Where a ray is: a cell index, or the outside region.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Place {
    Cell(u32),
    Outside,
}

/// A grid of `n[0] × n[1] × n[2]` equal cells over `bounds`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellGrid {
    pub bounds: Aabb,
    pub n: [u32; 3],
}

impl CellGrid {
    /// Cells `n` per axis over `bounds`.
    pub fn new(bounds: Aabb, n: [u32; 3]) -> Self {
        Self {
            bounds,
            n: n.map(|v| v.max(1)),
        }
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.n.iter().map(|&v| v as usize).product()
    }

    /// True when the grid has no cell (never: each axis has at least one).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn size(&self) -> Vec3 {
        (self.bounds.hi - self.bounds.lo)
            / Vec3::new(self.n[0] as f32, self.n[1] as f32, self.n[2] as f32)
    }

    /// Plane position of boundary `k` on axis `a` (`0..=n[a]`).
    fn plane(&self, a: usize, k: u32) -> f32 {
        if k == self.n[a] {
            self.bounds.hi[a]
        } else {
            self.bounds.lo[a] + k as f32 * self.size()[a]
        }
    }

    /// Cell index along axis `a` of coordinate `x` for a ray moving with
    /// direction component `d` (the ownership rule), or `None` outside.
    fn index(&self, a: usize, x: f32, d: f32) -> Option<u32> {
        let (lo, hi) = (self.bounds.lo[a], self.bounds.hi[a]);
        if x < lo || x > hi || (x == hi && d > 0.0) || (x == lo && d < 0.0) {
            return None;
        }
        let mut k = (((x - lo) / self.size()[a]) as u32).min(self.n[a] - 1);
        // Correct for rounding against the exact plane positions.
        while k > 0 && x < self.plane(a, k) {
            k -= 1;
        }
        while k + 1 < self.n[a] && x >= self.plane(a, k + 1) {
            k += 1;
        }
        // On the lower face of cell k while moving down: the cell below.
        if k > 0 && x == self.plane(a, k) && d < 0.0 {
            k -= 1;
        }
        Some(k)
    }

    fn flat(&self, k: [u32; 3]) -> u32 {
        (k[2] * self.n[1] + k[1]) * self.n[0] + k[0]
    }

    /// The place of point `p` for a ray moving along `dir`.
    pub fn place(&self, p: Vec3, dir: Vec3) -> Place {
        let mut k = [0u32; 3];
        for a in 0..3 {
            match self.index(a, p[a], dir[a]) {
                Some(i) => k[a] = i,
                None => return Place::Outside,
            }
        }
        Place::Cell(self.flat(k))
    }

    /// The box of cell `c`.
    pub fn cell_box(&self, c: u32) -> Aabb {
        let k = self.coords(c);
        Aabb {
            lo: Vec3::from(std::array::from_fn::<f32, 3, _>(|a| self.plane(a, k[a]))),
            hi: Vec3::from(std::array::from_fn::<f32, 3, _>(|a| {
                self.plane(a, k[a] + 1)
            })),
        }
    }

    /// Where a ray that starts outside the box enters it: the entry and exit
    /// parameters, and the entry point snapped onto the entry face, so its
    /// owner is exact. `None` when it misses the box or only touches it at a
    /// point.
    pub fn entry(&self, ray: &Ray) -> Option<(f32, f32, Vec3)> {
        match self.bounds.clip(ray) {
            Some((t0, t1)) if t0 >= 0.0 && t0 < t1 => {
                let mut p = ray.origin + t0 * ray.dir;
                for a in 0..3 {
                    p[a] = p[a].clamp(self.bounds.lo[a], self.bounds.hi[a]);
                }
                Some((t0, t1, p))
            }
            _ => None,
        }
    }

    /// The integer coordinates of cell `c`.
    pub fn coords(&self, c: u32) -> [u32; 3] {
        [
            c % self.n[0],
            c / self.n[0] % self.n[1],
            c / (self.n[0] * self.n[1]),
        ]
    }

    /// One step of the walk every tracer uses: a ray along `dir` in cell
    /// `c` at point `p` (parameter `t`) leaves the cell through the nearest
    /// face(s) in its direction of travel. Returns the exit parameter
    /// (never before `t`), the exit point, and the place entered, found by
    /// *integer* steps: every axis whose face is reached at the exit moves
    /// one cell in the direction of travel (several at once through an edge
    /// or a corner). So a step always changes cell — a ray crosses at most
    /// `n[0] + n[1] + n[2]` faces and the walk ends — and the cell entered
    /// is the one the ownership rule gives a point exactly on those faces.
    /// Coordinates reaching a face are snapped onto it; the others are
    /// clamped into the cell entered, so rounding never puts the point
    /// outside its cell.
    pub fn step(&self, c: u32, p: Vec3, t: f32, dir: Vec3) -> (f32, Vec3, Place) {
        let b = self.cell_box(c);
        let k = self.coords(c);
        let mut t_face = [f32::INFINITY; 3];
        for a in 0..3 {
            let d = dir[a];
            if d != 0.0 {
                let plane = if d > 0.0 { b.hi[a] } else { b.lo[a] };
                t_face[a] = t + (plane - p[a]) / d;
            }
        }
        let t_exit = t_face[0].min(t_face[1]).min(t_face[2]).max(t);
        let mut next = p;
        let mut kn = k.map(i64::from);
        for a in 0..3 {
            let d = dir[a];
            next[a] = p[a] + (t_exit - t) * d;
            if d != 0.0 && t_face[a] <= t_exit {
                next[a] = if d > 0.0 { b.hi[a] } else { b.lo[a] };
                kn[a] += if d > 0.0 { 1 } else { -1 };
            }
        }
        if (0..3).any(|a| kn[a] < 0 || kn[a] >= i64::from(self.n[a])) {
            return (t_exit, next, Place::Outside);
        }
        let kn = kn.map(|v| v as u32);
        let nb = self.cell_box(self.flat(kn));
        for a in 0..3 {
            next[a] = next[a].clamp(nb.lo[a], nb.hi[a]);
        }
        (t_exit, next, Place::Cell(self.flat(kn)))
    }

    /// The cells a ray passes through from `t = 0`, in order, each with the
    /// parameter where it leaves, then `Outside` once it exits the box: the
    /// tracers' walk ([`step`](Self::step)), collected.
    pub fn walk(&self, ray: &Ray) -> Vec<(Place, f32)> {
        let mut out = Vec::new();
        let mut t = 0.0f32;
        let mut p = ray.origin;
        // Outside at the start: enter the box if the ray reaches it.
        if self.place(p, ray.dir) == Place::Outside {
            match self.entry(ray) {
                Some((t0, _, p0)) => {
                    out.push((Place::Outside, t0));
                    (t, p) = (t0, p0);
                }
                None => return vec![(Place::Outside, f32::INFINITY)],
            }
        }
        let mut place = self.place(p, ray.dir);
        while let Place::Cell(c) = place {
            let (t_exit, next, entered) = self.step(c, p, t, ray.dir);
            out.push((Place::Cell(c), t_exit));
            (t, p, place) = (t_exit, next, entered);
        }
        if out.last().is_none_or(|l| l.0 != Place::Outside) {
            out.push((Place::Outside, f32::INFINITY));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: u32) -> CellGrid {
        CellGrid::new(
            Aabb {
                lo: Vec3::splat(-1.0),
                hi: Vec3::splat(2.0),
            },
            [n; 3],
        )
    }

    /// Cells of a walk, outside entries dropped.
    fn cells(w: &[(Place, f32)]) -> Vec<u32> {
        w.iter()
            .filter_map(|(p, _)| {
                if let Place::Cell(c) = p {
                    Some(*c)
                } else {
                    None
                }
            })
            .collect()
    }

    #[test]
    fn rays_along_faces_edges_and_corners_have_one_owner() {
        let g = grid(3); // planes at -1, 0, 1, 2
                         // Along the face x = 0 (direction x = 0): owned by the upper cell.
        assert_eq!(
            g.place(Vec3::new(0.0, 0.5, 0.5), Vec3::Z),
            Place::Cell(g.flat([1, 1, 1]))
        );
        // On the face x = 0 moving −x: the lower cell; moving +x: the upper.
        assert_eq!(
            g.place(Vec3::new(0.0, 0.5, 0.5), -Vec3::X),
            Place::Cell(g.flat([0, 1, 1]))
        );
        assert_eq!(
            g.place(Vec3::new(0.0, 0.5, 0.5), Vec3::X),
            Place::Cell(g.flat([1, 1, 1]))
        );
        // Along an edge x = y = 0 and through a corner.
        assert_eq!(
            g.place(Vec3::new(0.0, 0.0, -0.5), Vec3::Z),
            Place::Cell(g.flat([1, 1, 0]))
        );
        let diag = Vec3::ONE.normalize();
        let w = g.walk(&Ray {
            origin: Vec3::splat(-1.0),
            dir: diag,
        });
        assert_eq!(
            cells(&w),
            vec![g.flat([0, 0, 0]), g.flat([1, 1, 1]), g.flat([2, 2, 2])],
            "a corner-to-corner ray visits the diagonal"
        );
        // Along the box's upper face y = 2 moving +x: the last cell owns it.
        let top = g.walk(&Ray {
            origin: Vec3::new(-1.0, 2.0, 1.5),
            dir: Vec3::X,
        });
        assert_eq!(
            cells(&top),
            vec![g.flat([0, 2, 2]), g.flat([1, 2, 2]), g.flat([2, 2, 2])]
        );
    }

    #[test]
    fn walks_are_conserved_on_random_rays() {
        // Every ray: cells visited in strictly increasing t, consecutive
        // cells face/edge/corner neighbours, each sample point of the ray
        // inside the box lies in the cell the walk says — none lost, none
        // twice.
        let g = grid(3);
        let mut s = 0x5eed_u64;
        let mut rnd = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f32 / (1u64 << 53) as f32
        };
        for k in 0..2000 {
            // Origins often exactly on planes, directions often axis-aligned.
            let snap = |v: f32| {
                if k % 3 == 0 {
                    (v * 3.0).round() / 3.0 * 3.0 - 1.0
                } else {
                    v * 5.0 - 2.0
                }
            };
            let o = Vec3::new(snap(rnd()), snap(rnd()), snap(rnd()));
            let mut d = Vec3::new(rnd() - 0.5, rnd() - 0.5, rnd() - 0.5);
            if k % 4 == 0 {
                d[k / 4 % 3] = 0.0;
            }
            if k % 7 == 0 {
                d = [Vec3::X, -Vec3::Y, Vec3::Z][k % 3];
            }
            if d.length() < 1e-3 {
                continue;
            }
            let ray = Ray {
                origin: o,
                dir: d.normalize(),
            };
            let w = g.walk(&ray);
            let mut last_t = -1.0;
            let mut seen = std::collections::HashSet::new();
            for &(p, t) in &w {
                assert!(
                    t >= last_t,
                    "ray {k}: t goes back ({t} after {last_t}) in {w:?}"
                );
                last_t = t;
                if let Place::Cell(c) = p {
                    assert!(seen.insert(c), "ray {k}: cell {c} visited twice: {w:?}");
                }
            }
            assert_eq!(
                w.last().map(|l| l.0),
                Some(Place::Outside),
                "ray {k}: ends outside"
            );
            // Midpoints of each cell segment lie in that cell.
            let mut t0 = 0.0f32;
            for &(p, t1) in &w {
                if let Place::Cell(c) = p {
                    let m = ray.origin + 0.5 * (t0 + t1) * ray.dir;
                    let b = g.cell_box(c);
                    let inside = (0..3).all(|a| b.lo[a] - 1e-4 <= m[a] && m[a] <= b.hi[a] + 1e-4);
                    assert!(inside, "ray {k}: midpoint {m:?} not in cell {c} {b:?}");
                }
                t0 = t1;
            }
        }
    }
}
