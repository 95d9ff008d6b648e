//! `flexblock partition --report DIR`: a plot of the maximum data per node
//! against node count for every method, and pictures of a few slabs (their
//! projections) with each tree partition's cuts drawn; and the line plots
//! `flexblock trace --report` draws.

use anyhow::{anyhow, Context, Result};
use flexblock_partition::partitioners::{FlexBlockTree, PartitionInput};
use plotters::coord::ranged1d::ValueFormatter;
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
    let lines: Vec<Line> = series
        .iter()
        .map(|(name, pts)| {
            let p = pts.iter().map(|&(n, b)| (n as f64, (b as f64).max(1.0)));
            (name.clone(), p.collect())
        })
        .collect();
    let ymax = lines
        .iter()
        .flat_map(|l| l.1.iter().map(|p| p.1))
        .fold(1.0, f64::max)
        * 1.1;
    let xmax = lines
        .iter()
        .flat_map(|l| l.1.iter().map(|p| p.0))
        .fold(64.0, f64::max);
    let plot = Plot {
        title,
        x_desc: "render nodes",
        y_desc: "max data per node [bytes]",
        x: (3.0, xmax * 1.2),
        y: (ymax / 400.0, ymax),
        log: (true, true),
    };
    plot_lines(&plot, &lines, &out.join("max-data-per-node.png"))
}

/// A named polyline of `(x, y)` points.
pub type Line = (String, Vec<(f64, f64)>);

/// Axes and labels of a line plot.
#[derive(Debug)]
pub struct Plot<'a> {
    pub title: &'a str,
    pub x_desc: &'a str,
    pub y_desc: &'a str,
    /// Axis ranges.
    pub x: (f64, f64),
    pub y: (f64, f64),
    /// Logarithmic x and y axes.
    pub log: (bool, bool),
}

/// Writes a PNG line plot: one coloured line with point markers per series,
/// and a legend.
pub fn plot_lines(plot: &Plot, lines: &[Line], path: &Path) -> Result<()> {
    register_font()?;
    let (w, h) = (900u32, 600u32);
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let mut builder = ChartBuilder::on(&root);
        builder
            .caption(plot.title, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(80);
        let (x, y) = (plot.x.0..plot.x.1, plot.y.0..plot.y.1);
        match plot.log {
            (true, true) => draw(
                builder.build_cartesian_2d(x.log_scale(), y.log_scale()),
                plot,
                lines,
            ),
            (false, true) => draw(builder.build_cartesian_2d(x, y.log_scale()), plot, lines),
            (true, false) => draw(builder.build_cartesian_2d(x.log_scale(), y), plot, lines),
            (false, false) => draw(builder.build_cartesian_2d(x, y), plot, lines),
        }?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    image::save_buffer(path, &pixels, w, h, image::ColorType::Rgb8)
        .with_context(|| format!("writing {}", path.display()))
}

fn draw<'a, DB, X, Y, E>(
    chart: std::result::Result<ChartContext<'a, DB, Cartesian2d<X, Y>>, E>,
    plot: &Plot,
    lines: &[Line],
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
    E: std::fmt::Display,
{
    let mut chart = chart.map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(plot.x_desc)
        .y_desc(plot.y_desc)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (i, (name, pts)) in lines.iter().enumerate() {
        let c = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
            .map_err(|e| anyhow!("{e}"))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
            .map_err(|e| anyhow!("{e}"))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))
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

/// Writes `predicted-vs-measured.png`: each method's predicted frame time
/// against its measured parallel frame time (rows of `partition --json`
/// with both), and the line where they agree.
pub fn plot_predicted(rows: &[serde_json::Value], out: &Path, title: &str) -> Result<()> {
    let pts: Vec<(String, f64, f64)> = rows
        .iter()
        .filter_map(|r| {
            Some((
                r["method"].as_str()?.to_string(),
                r["predicted_ms"].as_f64()?,
                r["parallel_ms_computed"].as_f64()?,
            ))
        })
        .collect();
    let hi = pts.iter().map(|p| p.1.max(p.2)).fold(1e-3, f64::max) * 1.1;
    let mut lines: Vec<Line> = vec![("predicted = measured".into(), vec![(0.0, 0.0), (hi, hi)])];
    lines.extend(pts.iter().map(|(m, p, q)| (m.clone(), vec![(*p, *q)])));
    let plot = Plot {
        title,
        x_desc: "predicted frame time (ms)",
        y_desc: "measured parallel frame time (ms, computed from node times)",
        x: (0.0, hi),
        y: (0.0, hi),
        log: (false, false),
    };
    plot_lines(&plot, &lines, &out.join("predicted-vs-measured.png"))
}
