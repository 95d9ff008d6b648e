//! The picture `prep` leaves for a person to check the crop at a glance:
//! up to six slab-projection slices side by side (grey = non-empty column
//! count), each with the x-y outlines of the base bricks of its slab.

use anyhow::{Context, Result};
use flexblock_partition::store::Store;
use std::path::Path;

/// Writes the mosaic of `store` to `path` (PNG).
pub fn write(store: &Store, path: &Path) -> Result<()> {
    let slabs = store.slabs()?;
    let m = &store.manifest;
    let [nx, ny, _] = m.dims;
    // The six slabs with the most data, shown in z order.
    let mut pick: Vec<usize> = (0..slabs.len()).collect();
    pick.sort_by_key(|&i| std::cmp::Reverse(slabs[i].total()));
    pick.truncate(6);
    pick.sort_unstable();
    let scale = (256.0 / nx.max(ny).max(1) as f64).clamp(0.25, 4.0);
    let (w, h) = (
        ((nx as f64 * scale).ceil() as u32).max(1),
        ((ny as f64 * scale).ceil() as u32).max(1),
    );
    let cols = pick.len().clamp(1, 3) as u32;
    let rows = (pick.len() as u32).div_ceil(cols).max(1);
    let gap = 4;
    let mut img = image::RgbImage::from_pixel(
        cols * (w + gap) + gap,
        rows * (h + gap) + gap,
        image::Rgb([24, 24, 32]),
    );
    for (k, &i) in pick.iter().enumerate() {
        let s = &slabs[i];
        let max = s.counts.iter().copied().max().unwrap_or(1).max(1) as f64;
        let (ox, oy) = (
            gap + (k as u32 % cols) * (w + gap),
            gap + (k as u32 / cols) * (h + gap),
        );
        for py in 0..h {
            for px in 0..w {
                let (x, y) = ((px as f64 / scale) as u32, (py as f64 / scale) as u32);
                let c = s.count(x.min(nx - 1), y.min(ny - 1)) as f64;
                let g = if c > 0.0 {
                    (60.0 + 195.0 * (c / max).sqrt()) as u8
                } else {
                    0
                };
                img.put_pixel(ox + px, oy + py, image::Rgb([g, g, g]));
            }
        }
        for b in m
            .bricks
            .iter()
            .filter(|b| b.bbox.lo[2] < s.z1 && b.bbox.hi[2] > s.z0)
        {
            let to = |v: u32| (v as f64 * scale) as u32;
            let (x0, y0) = (to(b.bbox.lo[0]), to(b.bbox.lo[1]));
            let (x1, y1) = (
                to(b.bbox.hi[0]).min(w).max(x0 + 1) - 1,
                to(b.bbox.hi[1]).min(h).max(y0 + 1) - 1,
            );
            let c = image::Rgb([255, 140, 40]);
            for x in x0..=x1 {
                img.put_pixel(ox + x, oy + y0, c);
                img.put_pixel(ox + x, oy + y1, c);
            }
            for y in y0..=y1 {
                img.put_pixel(ox + x0, oy + y, c);
                img.put_pixel(ox + x1, oy + y, c);
            }
        }
    }
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))
}
