//! The picture `prep` leaves for a person to check the crop at a glance:
//! up to six slab-projection slices side by side (grey = non-empty column
//! count), each with the x-y outlines of the base bricks of its slab.

use anyhow::{Context, Result};
use flexblock_partition::store::Store;
use flexblock_partition::{Box3, SlabProjection};
use std::path::Path;

/// Writes the mosaic of `store` to `path` (PNG).
pub fn write(store: &Store, path: &Path) -> Result<()> {
    let slabs = store.slabs()?;
    let m = &store.manifest;
    // The six slabs with the most data, shown in z order, three per row.
    let pick = fullest(&slabs, 6);
    let size = Panel::fit(m.dims[0], m.dims[1], 256.0);
    let cols = pick.len().clamp(1, 3) as u32;
    let rows = (pick.len() as u32).div_ceil(cols).max(1);
    let mut img = canvas(&size, cols, rows);
    for (k, &i) in pick.iter().enumerate() {
        let panel = size.at(k as u32 % cols, k as u32 / cols);
        let s = &slabs[i];
        panel.projection(&mut img, s);
        for b in m
            .bricks
            .iter()
            .filter(|b| b.bbox.lo[2] < s.z1 && b.bbox.hi[2] > s.z0)
        {
            panel.outline(&mut img, &b.bbox, image::Rgb([255, 140, 40]));
        }
    }
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))
}

/// Indices of the `n` slabs with the most data, in z order.
pub fn fullest(slabs: &[SlabProjection], n: usize) -> Vec<usize> {
    let mut pick: Vec<usize> = (0..slabs.len()).collect();
    pick.sort_by_key(|&i| std::cmp::Reverse(slabs[i].total()));
    pick.truncate(n);
    pick.sort_unstable();
    pick
}

const GAP: u32 = 4;

/// A dark canvas for `cols × rows` panels of `size`.
pub fn canvas(size: &Panel, cols: u32, rows: u32) -> image::RgbImage {
    image::RgbImage::from_pixel(
        cols * (size.w + GAP) + GAP,
        rows * (size.h + GAP) + GAP,
        image::Rgb([24, 24, 32]),
    )
}

/// One picture of an `nx × ny` slice, scaled, at an offset in a canvas.
#[derive(Clone, Copy, Debug)]
pub struct Panel {
    nx: u32,
    ny: u32,
    scale: f64,
    w: u32,
    h: u32,
    ox: u32,
    oy: u32,
}

impl Panel {
    /// A panel whose longer side is about `pixels`.
    pub fn fit(nx: u32, ny: u32, pixels: f64) -> Self {
        let scale = (pixels / nx.max(ny).max(1) as f64).clamp(0.25, 4.0);
        let w = ((nx as f64 * scale).ceil() as u32).max(1);
        let h = ((ny as f64 * scale).ceil() as u32).max(1);
        Self {
            nx,
            ny,
            scale,
            w,
            h,
            ox: GAP,
            oy: GAP,
        }
    }

    /// The same panel in grid position `(col, row)`.
    pub fn at(&self, col: u32, row: u32) -> Self {
        Self {
            ox: GAP + col * (self.w + GAP),
            oy: GAP + row * (self.h + GAP),
            ..*self
        }
    }

    /// Grey by column count (square-root scale), black where empty.
    pub fn projection(&self, img: &mut image::RgbImage, s: &SlabProjection) {
        let max = s.counts.iter().copied().max().unwrap_or(1).max(1) as f64;
        for py in 0..self.h {
            for px in 0..self.w {
                let x = ((px as f64 / self.scale) as u32).min(self.nx - 1);
                let y = ((py as f64 / self.scale) as u32).min(self.ny - 1);
                let c = f64::from(s.count(x, y));
                let g = if c > 0.0 {
                    (60.0 + 195.0 * (c / max).sqrt()) as u8
                } else {
                    0
                };
                img.put_pixel(self.ox + px, self.oy + py, image::Rgb([g, g, g]));
            }
        }
    }

    /// The x-y outline of `b`, clipped to the panel.
    pub fn outline(&self, img: &mut image::RgbImage, b: &Box3, colour: image::Rgb<u8>) {
        let to = |v: u32| (v as f64 * self.scale) as u32;
        let (x0, y0) = (to(b.lo[0]).min(self.w - 1), to(b.lo[1]).min(self.h - 1));
        let x1 = (to(b.hi[0]).max(x0 + 1) - 1).min(self.w - 1);
        let y1 = (to(b.hi[1]).max(y0 + 1) - 1).min(self.h - 1);
        for x in x0..=x1 {
            img.put_pixel(self.ox + x, self.oy + y0, colour);
            img.put_pixel(self.ox + x, self.oy + y1, colour);
        }
        for y in y0..=y1 {
            img.put_pixel(self.ox + x0, self.oy + y, colour);
            img.put_pixel(self.ox + x1, self.oy + y, colour);
        }
    }
}
