//! Image pieces: premultiplied RGBA over a screen rectangle, the unit the
//! exchanges crop, send and blend. Blending is the ordered
//! `F(front, back) = (C_f + (1 − α_f)·C_b, α_f + (1 − α_f)·α_b)` of
//! docs/algorithms.md §13, the same formula the GPU compositor uses; pixels
//! outside a piece are transparent, so blending sparse pieces equals
//! blending the full-frame images they came from.

use crate::wire::Reader;

/// A screen rectangle `[x0, y0, x1, y1)` in frame pixels.
pub type Rect = [u32; 4];

/// Premultiplied RGBA pixels of `rect`, row by row.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Piece {
    pub rect: Rect,
    pub pixels: Vec<[f32; 4]>,
}

/// The overlap of two rectangles (possibly empty).
pub fn intersect(a: Rect, b: Rect) -> Rect {
    let x0 = a[0].max(b[0]);
    let y0 = a[1].max(b[1]);
    [x0, y0, a[2].min(b[2]).max(x0), a[3].min(b[3]).max(y0)]
}

/// Pixels in `r`.
pub fn area(r: Rect) -> u64 {
    u64::from(r[2].saturating_sub(r[0])) * u64::from(r[3].saturating_sub(r[1]))
}

/// The smallest rectangle holding both (an empty one holds nothing).
fn union(a: Rect, b: Rect) -> Rect {
    match (area(a), area(b)) {
        (0, _) => b,
        (_, 0) => a,
        _ => [
            a[0].min(b[0]),
            a[1].min(b[1]),
            a[2].max(b[2]),
            a[3].max(b[3]),
        ],
    }
}

/// `r` cut into `k` strips across its longer side (ties: across x), strip
/// `m` of them; the same `r` and `k` always give the same strips.
pub fn strip(r: Rect, k: u32, m: u32) -> Rect {
    let (w, h) = (r[2] - r[0], r[3] - r[1]);
    let cut = |lo: u32, len: u32| {
        let at = |i: u32| lo + (u64::from(len) * u64::from(i) / u64::from(k)) as u32;
        (at(m), at(m + 1))
    };
    if w >= h {
        let (a, b) = cut(r[0], w);
        [a, r[1], b, r[3]]
    } else {
        let (a, b) = cut(r[1], h);
        [r[0], a, r[2], b]
    }
}

impl Piece {
    /// A transparent piece over nothing.
    pub fn empty() -> Self {
        Self::default()
    }

    /// `pixels` of a `width`-wide image, over `rect`.
    pub fn new(rect: Rect, pixels: Vec<[f32; 4]>) -> Option<Self> {
        (pixels.len() as u64 == area(rect) && rect[0] <= rect[2] && rect[1] <= rect[3])
            .then_some(Self { rect, pixels })
    }

    fn width(&self) -> usize {
        (self.rect[2] - self.rect[0]) as usize
    }

    /// The part of this piece inside `r`.
    pub fn crop(&self, r: Rect) -> Piece {
        let c = intersect(self.rect, r);
        if area(c) == 0 {
            return Piece::empty();
        }
        let w = self.width();
        let mut pixels = Vec::with_capacity(area(c) as usize);
        for y in c[1]..c[3] {
            let row = (y - self.rect[1]) as usize * w;
            let a = row + (c[0] - self.rect[0]) as usize;
            pixels.extend_from_slice(&self.pixels[a..a + (c[2] - c[0]) as usize]);
        }
        Piece { rect: c, pixels }
    }

    /// `front` over `back`, over the rectangle holding both.
    pub fn over(front: &Piece, back: &Piece) -> Piece {
        if area(back.rect) == 0 {
            return front.clone();
        }
        if area(front.rect) == 0 {
            return back.clone();
        }
        let rect = union(front.rect, back.rect);
        let mut out = Piece {
            rect,
            pixels: vec![[0.0; 4]; area(rect) as usize],
        };
        out.paste(back);
        out.blend_front(front);
        out
    }

    /// `front` over `back` like [`Piece::over`], blending in place when
    /// one rectangle holds the other (no new buffer).
    pub fn over_owned(front: Piece, mut back: Piece) -> Piece {
        if area(back.rect) == 0 {
            return front;
        }
        if area(front.rect) == 0 {
            return back;
        }
        if intersect(front.rect, back.rect) == back.rect {
            // The back lies inside the front: blend it behind.
            let mut front = front;
            front.blend_back(&back);
            return front;
        }
        if intersect(front.rect, back.rect) == front.rect {
            back.blend_front(&front);
            return back;
        }
        Piece::over(&front, &back)
    }

    /// Blends `back` behind this piece's pixels where they overlap.
    fn blend_back(&mut self, back: &Piece) {
        self.each_overlap(back, |dst, b| {
            let t = 1.0 - dst[3];
            *dst = std::array::from_fn(|c| dst[c] + t * b[c]);
        });
    }

    /// A transparent piece over `rect`.
    pub fn transparent(rect: Rect) -> Self {
        Self {
            rect,
            pixels: vec![[0.0; 4]; area(rect) as usize],
        }
    }

    /// Copies `p`'s pixels into this piece (where they overlap).
    pub fn paste(&mut self, p: &Piece) {
        self.each_overlap(p, |dst, src| *dst = *src);
    }

    /// Blends `front` in front of this piece's pixels where they overlap.
    fn blend_front(&mut self, front: &Piece) {
        self.each_overlap(front, |dst, f| {
            let t = 1.0 - f[3];
            *dst = std::array::from_fn(|c| f[c] + t * dst[c]);
        });
    }

    fn each_overlap(&mut self, p: &Piece, mut op: impl FnMut(&mut [f32; 4], &[f32; 4])) {
        let c = intersect(self.rect, p.rect);
        let (w, pw) = (self.width(), p.width());
        for y in c[1]..c[3] {
            let d = (y - self.rect[1]) as usize * w + (c[0] - self.rect[0]) as usize;
            let s = (y - p.rect[1]) as usize * pw + (c[0] - p.rect[0]) as usize;
            let n = (c[2] - c[0]) as usize;
            for (dst, src) in self.pixels[d..d + n].iter_mut().zip(&p.pixels[s..s + n]) {
                op(dst, src);
            }
        }
    }

    /// Bytes this piece takes on the wire.
    pub fn wire_bytes(&self) -> u64 {
        16 + 16 * self.pixels.len() as u64
    }

    /// Appends the part of this piece inside `r` to a message: its
    /// rectangle, then its pixels little-endian (on a little-endian host,
    /// row by row as they lie in memory), with no cropped copy in between;
    /// false (nothing written) when that part is empty.
    pub(crate) fn encode_crop(&self, r: Rect, out: &mut Vec<u8>) -> bool {
        let c = intersect(self.rect, r);
        if area(c) == 0 {
            return false;
        }
        for v in c {
            out.extend_from_slice(&v.to_le_bytes());
        }
        let w = self.width();
        out.reserve(area(c) as usize * 16);
        for y in c[1]..c[3] {
            let a = (y - self.rect[1]) as usize * w + (c[0] - self.rect[0]) as usize;
            let row = &self.pixels[a..a + (c[2] - c[0]) as usize];
            if cfg!(target_endian = "little") {
                out.extend_from_slice(bytemuck::cast_slice(row));
            } else {
                for v in row.iter().flatten() {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        true
    }

    /// Reads a piece from a message; `None` when it is short or its
    /// rectangle is not inside `bounds`.
    pub(crate) fn decode(r: &mut Reader<'_>, bounds: Rect) -> Option<Piece> {
        let rect = [r.u32()?, r.u32()?, r.u32()?, r.u32()?];
        if rect[0] > rect[2] || rect[1] > rect[3] || intersect(rect, bounds) != rect {
            return None;
        }
        let n = area(rect);
        let raw = r.bytes(n.checked_mul(16)?)?;
        let mut pixels: Vec<[f32; 4]> = vec![[0.0; 4]; n as usize];
        // A copy of the bytes (the message need not be aligned for f32).
        bytemuck::cast_slice_mut::<[f32; 4], u8>(&mut pixels).copy_from_slice(raw);
        if cfg!(target_endian = "big") {
            for c in pixels.iter_mut().flatten() {
                *c = f32::from_bits(c.to_bits().swap_bytes());
            }
        }
        Some(Piece { rect, pixels })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn piece(rect: Rect, seed: u32) -> Piece {
        let n = area(rect) as usize;
        let pixels = (0..n)
            .map(|i| {
                let a = ((i as u32 * 7 + seed) % 11) as f32 / 10.0;
                [a * 0.5, a * 0.25, a, a]
            })
            .collect();
        Piece { rect, pixels }
    }

    #[test]
    fn strips_tile_their_rectangle() {
        for r in [[0, 0, 7, 3], [2, 5, 4, 17], [0, 0, 1, 1], [3, 3, 3, 9]] {
            for k in 1..6 {
                let total: u64 = (0..k).map(|m| area(strip(r, k, m))).sum();
                assert_eq!(total, area(r), "{r:?} in {k}");
                for m in 0..k {
                    assert_eq!(intersect(strip(r, k, m), r), strip(r, k, m));
                }
            }
        }
    }

    #[test]
    fn over_equals_the_dense_blend() {
        let (a, b) = (piece([1, 2, 6, 5], 3), piece([4, 0, 9, 4], 5));
        let full = [0, 0, 10, 6];
        let mut fa = Piece::new(full, vec![[0.0; 4]; 60]).expect("piece");
        fa.paste(&a);
        let mut fb = fa.clone();
        fb.pixels.fill([0.0; 4]);
        fb.paste(&b);
        let dense = Piece::over(&fa, &fb);
        let sparse = Piece::over(&a, &b);
        let mut back = Piece::new(full, vec![[0.0; 4]; 60]).expect("piece");
        back.paste(&sparse);
        assert_eq!(back, dense);
    }

    #[test]
    fn encode_decode_round_trips_and_rejects_garbage() {
        let p = piece([2, 3, 5, 9], 1);
        let mut bytes = Vec::new();
        assert!(p.encode_crop(p.rect, &mut bytes));
        assert_eq!(bytes.len() as u64, p.wire_bytes());
        let got = Piece::decode(&mut Reader::new(&bytes), [0, 0, 10, 10]);
        assert_eq!(got.as_ref(), Some(&p));
        let mut cropped = Vec::new();
        assert!(p.encode_crop([3, 4, 9, 7], &mut cropped));
        let mut expected = Vec::new();
        let c = p.crop([3, 4, 9, 7]);
        assert!(c.encode_crop(c.rect, &mut expected));
        assert_eq!(cropped, expected);
        assert!(!p.encode_crop([6, 0, 9, 9], &mut cropped));
        assert!(Piece::decode(&mut Reader::new(&bytes), [0, 0, 4, 10]).is_none());
        assert!(
            Piece::decode(&mut Reader::new(&bytes[..bytes.len() - 1]), [0, 0, 10, 10]).is_none()
        );
    }
}
