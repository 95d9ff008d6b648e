//! `flexblock bench`: what accuracy costs in time, for every knob — one
//! command that measures each quality knob of ray casting, ray tracing and
//! partitioning on this machine's device against a converged reference,
//! and writes `bench.json`, one PNG plot per section with its Pareto front,
//! and a `report.md` that shows each plot with a line on what it means.
//!
//! Every knob is varied alone from the defaults, so each point answers
//! "what does turning this one knob buy or cost". Timings are medians of
//! repeated frames; errors are RMSE over premultiplied RGBA.

mod dp;
mod raycast;
mod raytrace;

use crate::report::{plot_lines, Line, Plot};
use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Options of `flexblock bench`.
#[derive(Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct BenchArgs {
    /// A short run (about a minute on a 2-core CPU device): smaller images
    /// and volumes, fewer frames. The figures are noisier, the shapes the
    /// same.
    #[arg(long)]
    pub quick: bool,

    /// Directory for bench.json, the plots (PNG) and report.md.
    #[arg(long, short, value_name = "DIR", default_value = "out/bench")]
    pub output: PathBuf,

    /// Sections to run: raycast, raytrace, dp (comma-separated).
    #[arg(
        long,
        value_name = "LIST",
        default_value = "raycast,raytrace,dp",
        value_delimiter = ','
    )]
    pub sections: Vec<String>,
}

/// One measured configuration.
#[derive(Clone, Debug, Serialize)]
pub struct Point {
    /// The knob varied, and its value here.
    pub knob: String,
    pub value: String,
    /// Time (x axis) and error (y axis) in the section's units.
    pub time: f64,
    pub error: f64,
    /// Every knob at its default.
    pub default: bool,
    /// No other point is both faster and more accurate.
    pub pareto: bool,
    /// Other figures (passes, rays, …).
    pub extra: serde_json::Value,
}

/// One plot's worth of points.
#[derive(Clone, Debug, Serialize)]
pub struct Section {
    pub name: String,
    pub title: String,
    pub time_desc: String,
    pub error_desc: String,
    /// What the error is measured against.
    pub reference: String,
    /// One line on how to read the plot.
    pub meaning: String,
    pub points: Vec<Point>,
}

impl Section {
    /// Marks the Pareto front: points no other point beats on both axes.
    fn mark_pareto(&mut self) {
        let pts: Vec<(f64, f64)> = self.points.iter().map(|p| (p.time, p.error)).collect();
        for (i, p) in self.points.iter_mut().enumerate() {
            p.pareto = !pts.iter().enumerate().any(|(j, q)| {
                j != i && q.0 <= pts[i].0 && q.1 <= pts[i].1 && (q.0 < pts[i].0 || q.1 < pts[i].1)
            });
        }
    }
}

/// How big a run the sections make (`--quick` or full).
pub(crate) struct Sizes {
    pub quick: bool,
    /// Timed frames per configuration (after one warm-up).
    pub frames: usize,
}

/// Runs `flexblock bench`.
pub fn run(args: &BenchArgs) -> Result<()> {
    let out = &args.output;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let sizes = Sizes {
        quick: args.quick,
        frames: if args.quick { 2 } else { 4 },
    };
    let mut sections = Vec::new();
    let mut device_name = String::from("none");
    for name in &args.sections {
        eprintln!("bench: {name}…");
        let s = match name.as_str() {
            "raycast" => {
                let (s, dev) = raycast::run(&sizes)?;
                device_name = dev;
                s
            }
            "raytrace" => raytrace::run(&sizes, out)?,
            "dp" => dp::run(&sizes, out)?,
            other => anyhow::bail!("unknown section `{other}` (raycast, raytrace, dp)"),
        };
        sections.push(s);
    }
    for s in &mut sections {
        s.mark_pareto();
        plot(s, &out.join(format!("{}.png", s.name)))?;
    }
    let json = serde_json::json!({
        "device": device_name,
        "quick": args.quick,
        "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "sections": sections,
    });
    let path = out.join("bench.json");
    std::fs::write(&path, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", path.display()))?;
    let report = report(&sections, &device_name, args.quick);
    let md = out.join("report.md");
    std::fs::write(&md, report).with_context(|| format!("writing {}", md.display()))?;
    for s in &sections {
        crate::emit(&format!("{}: {}", s.name, s.title));
        for p in &s.points {
            crate::emit(&format!(
                "  {:<22} {:<14} {:>10.3} {:>12.3e}{}{}",
                p.knob,
                p.value,
                p.time,
                p.error,
                if p.default { "  default" } else { "" },
                if p.pareto { "  pareto" } else { "" },
            ));
        }
    }
    eprintln!(
        "bench: wrote {}, {} and the plots",
        path.display(),
        md.display()
    );
    Ok(())
}

/// The plot: one series per knob (its values in order), the Pareto front,
/// and the defaults.
fn plot(s: &Section, path: &Path) -> Result<()> {
    let floor = 1e-9;
    let mut knobs: Vec<&str> = Vec::new();
    for p in s.points.iter().filter(|p| !p.default) {
        if !knobs.contains(&p.knob.as_str()) {
            knobs.push(&p.knob);
        }
    }
    // Each knob's line runs through the defaults, in order of time.
    let at = |p: &Point| (p.time, p.error.max(floor));
    let mut lines: Vec<Line> = knobs
        .iter()
        .map(|k| {
            let mut pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter(|p| p.knob == *k || p.default)
                .map(at)
                .collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            (k.to_string(), pts)
        })
        .collect();
    let mut front: Vec<(f64, f64)> = s
        .points
        .iter()
        .filter(|p| p.pareto)
        .map(|p| (p.time, p.error.max(floor)))
        .collect();
    front.sort_by(|a, b| a.0.total_cmp(&b.0));
    lines.push(("Pareto front".into(), front));
    let defaults: Vec<(f64, f64)> = s
        .points
        .iter()
        .filter(|p| p.default)
        .map(|p| (p.time, p.error.max(floor)))
        .take(1)
        .collect();
    lines.push(("defaults".into(), defaults));
    let xs = s.points.iter().map(|p| p.time.max(1e-6));
    let ys = s.points.iter().map(|p| p.error.max(floor));
    let (x0, x1) = xs.fold((f64::MAX, 0.0f64), |(a, b), x| (a.min(x), b.max(x)));
    let (y0, y1) = ys.fold((f64::MAX, 0.0f64), |(a, b), y| (a.min(y), b.max(y)));
    let plot = Plot {
        title: &s.title,
        x_desc: &s.time_desc,
        y_desc: &s.error_desc,
        x: (x0 / 1.3, x1 * 1.3),
        y: (y0 / 1.5, y1 * 1.5),
        log: (true, true),
    };
    plot_lines(&plot, &lines, path)
}

fn report(sections: &[Section], device: &str, quick: bool) -> String {
    let mut md =
        format!(
        "# flexblock bench\n\nDevice: {device}{}. Each knob is varied alone from the defaults; \
         time is the median of repeated frames, error the RMSE over premultiplied RGBA \
         against a converged reference. A point is on the Pareto front when no other point \
         is both faster and more accurate.\n",
        if quick { " (`--quick`: small sizes, noisy)" } else { "" }
    );
    for s in sections {
        md.push_str(&format!(
            "\n## {}\n\n![{}]({}.png)\n\n{}\n\nReference: {}.\n\n| knob | value | {} | {} | |\n|---|---|---:|---:|---|\n",
            s.title, s.name, s.name, s.meaning, s.reference, s.time_desc, s.error_desc
        ));
        for p in &s.points {
            let tags: Vec<&str> = [(p.default, "default"), (p.pareto, "Pareto")]
                .iter()
                .filter(|t| t.0)
                .map(|t| t.1)
                .collect();
            md.push_str(&format!(
                "| {} | {} | {:.3} | {:.3e} | {} |\n",
                p.knob,
                p.value,
                p.time,
                p.error,
                tags.join(", ")
            ));
        }
    }
    md
}
