//! `flexblock bench --quick` writes its report: the JSON's sections and
//! fields, one plot per section and a report.md that shows them. Files
//! and fields only — never timings.

mod common;
use common::{flexblock, stderr};

#[test]
fn bench_quick_writes_json_plots_and_report() {
    let dir = tempfile::tempdir().expect("dir");
    let out = dir.path().join("bench");
    let o = flexblock(&["bench", "--quick", "--output", out.to_str().expect("utf8")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).expect("json"))
            .expect("valid JSON");
    assert_eq!(json["quick"], true);
    assert!(json["device"].as_str().is_some_and(|d| !d.is_empty()));
    let sections = json["sections"].as_array().expect("sections");
    let names: Vec<&str> = sections.iter().filter_map(|s| s["name"].as_str()).collect();
    assert_eq!(names, ["raycast", "raytrace", "dp"]);
    let report = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    for s in sections {
        let name = s["name"].as_str().expect("name");
        let points = s["points"].as_array().expect("points");
        assert!(points.len() >= 5, "{name}: {} points", points.len());
        for p in points {
            for f in ["time", "error"] {
                assert!(
                    p[f].as_f64().is_some_and(|v| v.is_finite() && v >= 0.0),
                    "{name}: {p}"
                );
            }
            assert!(
                p["knob"].is_string() && p["value"].is_string(),
                "{name}: {p}"
            );
        }
        let defaults = points.iter().filter(|p| p["default"] == true).count();
        assert_eq!(defaults, 1, "{name}: one point holds every default");
        assert!(
            points.iter().any(|p| p["pareto"] == true),
            "{name}: a Pareto front"
        );
        for f in ["title", "time_desc", "error_desc", "reference", "meaning"] {
            assert!(s[f].as_str().is_some_and(|t| !t.is_empty()), "{name}: {f}");
        }
        let png = out.join(format!("{name}.png"));
        let img = image::open(&png).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
        assert!(img.width() > 100 && img.height() > 100);
        assert!(
            report.contains(&format!("({name}.png)")),
            "report shows {name}.png"
        );
    }
    // Knobs of every section are there.
    let knobs = |i: usize| -> Vec<String> {
        sections[i]["points"]
            .as_array()
            .expect("points")
            .iter()
            .filter_map(|p| p["knob"].as_str().map(String::from))
            .collect()
    };
    for k in [
        "step",
        "early termination",
        "filter",
        "gradient",
        "TF table",
        "brick size",
        "device budget",
    ] {
        assert!(knobs(0).iter().any(|x| x == k), "raycast knob {k}");
    }
    for k in ["ray depth", "shadows", "throughput cut-off"] {
        assert!(knobs(1).iter().any(|x| x == k), "raytrace knob {k}");
    }
    assert!(knobs(2).iter().any(|x| x.starts_with("stages")));
    // More budget-limited passes than the unlimited frame.
    let passes: Vec<u64> = sections[0]["points"]
        .as_array()
        .expect("points")
        .iter()
        .filter(|p| p["knob"] == "device budget")
        .filter_map(|p| p["extra"]["passes"].as_u64())
        .collect();
    let default_passes = sections[0]["points"]
        .as_array()
        .expect("points")
        .iter()
        .find(|p| p["default"] == true)
        .and_then(|p| p["extra"]["passes"].as_u64())
        .expect("default passes");
    assert!(
        passes.iter().any(|&p| p > default_passes),
        "{passes:?} vs {default_passes}"
    );
}

/// `benches/gpu.sh --quick` (the discrete-GPU script, small) runs here on
/// the test binary: one line per case with the round-trip figures, and the
/// resident orbit's frames after the first are one submission each with
/// at most one host wait. Counts only — never timings.
#[test]
fn gpu_script_quick_reports_every_case() {
    let dir = tempfile::tempdir().expect("dir");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../benches/gpu.sh");
    let o = std::process::Command::new("bash")
        .args([script, "--quick"])
        .env("FLEXBLOCK", env!("CARGO_BIN_EXE_flexblock"))
        .env("OUT", dir.path())
        .output()
        .expect("run gpu.sh");
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    let rows: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    let cases: Vec<&str> = rows.iter().filter_map(|r| r["case"].as_str()).collect();
    assert_eq!(
        cases,
        ["resident", "multipass", "lake", "tunnel", "head-mirrors"]
    );
    for r in &rows {
        for f in ["submissions", "host_waits", "host_blocked_ms", "frame_ms"] {
            assert!(r[f].as_f64().is_some_and(|v| v >= 0.0), "{f} in {r}");
        }
    }
    let resident = &rows[0];
    assert_eq!(resident["submissions"], 1, "{resident}");
    assert!(
        resident["host_waits"].as_f64().expect("waits") <= 1.0,
        "{resident}"
    );
    let multipass = &rows[1];
    assert!(
        multipass["passes"].as_f64().expect("passes") > 2.0,
        "{multipass}"
    );
    let saved = std::fs::read_to_string(dir.path().join("gpu.jsonl")).expect("gpu.jsonl");
    assert_eq!(saved.lines().count(), 5);
}
