//! `flexblock partition --report DIR`: a plot of the maximum data per node
//! against node count for every method, and pictures of a few slabs (their
//! projections) with each tree partition's cuts drawn.

use anyhow::{anyhow, Context, Result};
use flexblock_partition::partitioners::{FlexBlockTree, PartitionInput};
use plotters::prelude::*;
use std::path::Path;

/// One method's maximum bytes per node at each node count.
pub type Series = (String, Vec<(usize, u64)>);

fn register_font() -> Result<()> {
    const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
    let bytes = std::fs::read(FONT)
        .with_context(|| format!("{FONT} (install fonts-dejavu-core: scripts/setup.sh)"))?;
    let leaked: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, leaked)
        .map_err(|_| anyhow!("{FONT}: not a usable font"))
}

/// Writes `max-data-per-node.png`: one line per method.
pub fn plot_max_data(series: &[Series], out: &Path, title: &str) -> Result<()> {
    register_font()?;
    let (w, h) = (900u32, 600u32);
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let ymax = series
            .iter()
            .flat_map(|s| s.1.iter().map(|p| p.1))
            .max()
            .unwrap_or(1) as f64
            * 1.1;
        let xmax = series
            .iter()
            .flat_map(|s| s.1.iter().map(|p| p.0))
            .max()
            .unwrap_or(64) as f64;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(
                (3.0..xmax * 1.2).log_scale(),
                (ymax / 400.0..ymax).log_scale(),
            )
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("render nodes")
            .y_desc("max data per node [bytes]")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for (i, (name, pts)) in series.iter().enumerate() {
            let c = Palette99::pick(i).to_rgba();
            let data: Vec<(f64, f64)> = pts
                .iter()
                .map(|&(n, b)| (n as f64, (b as f64).max(1.0)))
                .collect();
            chart
                .draw_series(LineSeries::new(data.clone(), c.stroke_width(2)))
                .map_err(|e| anyhow!("{e}"))?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            chart
                .draw_series(data.iter().map(|&p| Circle::new(p, 4, c.filled())))
                .map_err(|e| anyhow!("{e}"))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    let path = out.join("max-data-per-node.png");
    image::save_buffer(&path, &pixels, w, h, image::ColorType::Rgb8)
        .with_context(|| format!("writing {}", path.display()))
}

/// Writes `cuts-METHOD.png`: three slabs (the fullest) of the projections,
/// grey by column count, with the x-y outlines of the cells that reach each
/// slab.
pub fn draw_cuts(
    input: &PartitionInput<'_>,
    tree: &FlexBlockTree,
    name: &str,
    out: &Path,
) -> Result<()> {
    use crate::mosaic::{canvas, fullest, Panel};
    let pick = fullest(&input.slabs, 3);
    let size = Panel::fit(input.dims[0], input.dims[1], 220.0);
    let mut img = canvas(&size, pick.len().max(1) as u32, 1);
    for (k, &i) in pick.iter().enumerate() {
        let panel = size.at(k as u32, 0);
        let s = &input.slabs[i];
        panel.projection(&mut img, s);
        let reaching = tree
            .cells
            .iter()
            .enumerate()
            .filter(|(_, c)| c.bounds.lo[2] < s.z1 && c.bounds.hi[2] > s.z0);
        for (ci, c) in reaching {
            let colour = image::Rgb([60 + (ci * 97 % 196) as u8, 200 - (ci * 53 % 140) as u8, 255]);
            panel.outline(&mut img, &c.bounds, colour);
        }
    }
    let path = out.join(format!("cuts-{name}.png"));
    img.save(&path)
        .with_context(|| format!("writing {}", path.display()))
}
