//! Helpers shared by the benchmarks in `benches/benches/`: medians, JSON
//! output under `out/bench/`, and plot fonts.

use std::path::PathBuf;

/// Median of `values` (mean of the middle two for even counts).
pub fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// `out/bench/` at the workspace root, created if missing.
pub fn out_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../out/bench");
    let _ = std::fs::create_dir_all(&dir);
    dir
}

/// Registers DejaVu Sans (Debian `fonts-dejavu-core`, installed by
/// `scripts/setup.sh`) as plotters' "sans-serif".
pub fn register_plot_font() -> Result<(), String> {
    const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
    let bytes = std::fs::read(FONT).map_err(|e| format!("{FONT}: {e} (run scripts/setup.sh)"))?;
    let leaked: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, leaked)
        .map_err(|_| format!("{FONT}: not a usable TrueType font"))
}

#[cfg(test)]
mod tests {
    use super::median;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&mut []).is_nan());
    }
}
