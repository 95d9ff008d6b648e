//! `view --script`: steps run one after another, each once the window has
//! settled, so that tests and demos drive the real window without a user
//! (Xvfb has no window manager and nobody to move the mouse).

use super::camera::Gesture;
use anyhow::{bail, Context, Result};
use std::path::PathBuf;

/// One scripted step.
#[derive(Clone, Debug, PartialEq)]
pub enum Step {
    /// Write the presented swapchain image (copied before present) as PNG.
    Shot(PathBuf),
    /// Ask the window system for a new inner size; the next step waits
    /// until the window has it and has settled again.
    Resize(u32, u32),
    /// A synthetic mouse gesture.
    Gesture(Gesture),
    /// A key press, by name (see `controls::action_for`).
    Key(String),
    /// Keep the settled window open this long (for an outside screenshot).
    Hold(std::time::Duration),
    /// Shows or hides the panel.
    Panel(bool),
    /// Writes the transfer function in use as `render --tf` reads it.
    TfSave(PathBuf),
    /// Loads a transfer function as `render --tf FILE.json` does (a
    /// ParaView preset too, `FILE.json#NAME`).
    Tf(PathBuf),
    /// Sets the control point at value V to RGBA (adds it if none is at V):
    /// `[v, r, g, b, a]`.
    TfPoint([f32; 5]),
    /// Moves the slice views' crosshair to this voxel (full resolution).
    Slice([f32; 3]),
    /// Writes the three slice views as PREFIX-axial.png, -coronal.png,
    /// -sagittal.png.
    ShotSlices(PathBuf),
    /// Keeps only this box (voxel coordinates of full resolution).
    ClipBox([[f32; 2]; 3]),
    /// Keeps only `n·u ≤ d` (voxel coordinates of full resolution).
    ClipPlane([f32; 4]),
    /// A screenshot with the panel.
    ShotUi(PathBuf),
    /// A click (press and release) at window pixel (x, y) into the panel.
    UiClick(f32, f32),
    /// A drag in the panel from (x0, y0) to (x1, y1).
    UiDrag(f32, f32, f32, f32),
    Quit,
}

/// Parses `shot:PATH.png,resize:WxH,drag:DX:DY,pan:DX:DY,zoom:N,key:K,hold:SECONDS,quit`.
pub fn parse(text: &str) -> Result<Vec<Step>> {
    let num = |s: &str, what: &str| -> Result<f32> {
        let v: f32 = s
            .parse()
            .with_context(|| format!("--script: `{s}` is not a number ({what})"))?;
        if !v.is_finite() {
            bail!("--script: {what} must be finite");
        }
        Ok(v)
    };
    let mut steps = Vec::new();
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (name, rest) = item.split_once(':').unwrap_or((item, ""));
        let parts: Vec<&str> = rest.split(':').collect();
        let step = match (name, parts.as_slice()) {
            ("shot", [p]) if !p.is_empty() => {
                if !p.to_lowercase().ends_with(".png") {
                    bail!("--script: shot:{p}: the screenshot must be a .png file");
                }
                Step::Shot(PathBuf::from(p))
            }
            ("resize", [s]) => {
                let (w, h) = crate::render::size_parser(s)
                    .map_err(|e| anyhow::anyhow!("--script: resize:{s}: {e}"))?;
                Step::Resize(w, h)
            }
            ("drag", [dx, dy]) => Step::Gesture(Gesture::Orbit {
                dx: num(dx, "drag dx")?,
                dy: num(dy, "drag dy")?,
            }),
            ("pan", [dx, dy]) => Step::Gesture(Gesture::Pan {
                dx: num(dx, "pan dx")?,
                dy: num(dy, "pan dy")?,
            }),
            ("zoom", [n]) => Step::Gesture(Gesture::Zoom {
                notches: num(n, "zoom notches")?,
            }),
            ("key", [k]) if super::controls::action_for(k).is_some() => Step::Key(k.to_string()),
            ("key", [k]) => {
                bail!("--script: key:{k}: not a viewer key (see `flexblock view --help`)")
            }
            ("hold", [t]) => {
                let secs = num(t, "hold seconds")?;
                if !(0.0..=3600.0).contains(&secs) {
                    bail!("--script: hold:{t}: between 0 and 3600 seconds");
                }
                Step::Hold(std::time::Duration::from_secs_f32(secs))
            }
            ("panel", [v]) if *v == "on" || *v == "off" => Step::Panel(*v == "on"),
            ("tf-save", [p]) if p.to_lowercase().ends_with(".json") => Step::TfSave(PathBuf::from(p)),
            ("tf", [p]) if flexblock_raytrace::TransferFunction::is_file_spec(p) => {
                Step::Tf(PathBuf::from(p))
            }
            ("tf-point", [v, r, g, b, a]) => {
                let p = [
                    num(v, "tf-point value")?,
                    num(r, "tf-point red")?,
                    num(g, "tf-point green")?,
                    num(b, "tf-point blue")?,
                    num(a, "tf-point opacity")?,
                ];
                if p[1..].iter().any(|c| !(0.0..=1.0).contains(c)) {
                    bail!("--script: {item}: colour and opacity must lie in [0, 1]");
                }
                Step::TfPoint(p)
            }
            ("slice", [x, y, z]) => Step::Slice([
                num(x, "slice x")?,
                num(y, "slice y")?,
                num(z, "slice z")?,
            ]),
            ("shot-slices", [p]) if !p.is_empty() => Step::ShotSlices(PathBuf::from(p)),
            ("clip-box", [x0, x1, y0, y1, z0, z1]) => {
                let b = [
                    [num(x0, "clip-box x0")?, num(x1, "clip-box x1")?],
                    [num(y0, "clip-box y0")?, num(y1, "clip-box y1")?],
                    [num(z0, "clip-box z0")?, num(z1, "clip-box z1")?],
                ];
                if b.iter().any(|r| r[0] >= r[1]) {
                    bail!("--script: {item}: each axis needs LO < HI");
                }
                Step::ClipBox(b)
            }
            ("clip-plane", [nx, ny, nz, d]) => {
                let p = [num(nx, "clip-plane nx")?, num(ny, "clip-plane ny")?, num(nz, "clip-plane nz")?, num(d, "clip-plane d")?];
                if p[..3] == [0.0; 3] {
                    bail!("--script: {item}: the plane's normal must not be 0");
                }
                Step::ClipPlane(p)
            }
            ("shot-ui", [p]) if p.to_lowercase().ends_with(".png") => Step::ShotUi(PathBuf::from(p)),
            ("ui-click", [x, y]) => Step::UiClick(num(x, "ui-click x")?, num(y, "ui-click y")?),
            ("ui-drag", [x0, y0, x1, y1]) => Step::UiDrag(
                num(x0, "ui-drag x0")?,
                num(y0, "ui-drag y0")?,
                num(x1, "ui-drag x1")?,
                num(y1, "ui-drag y1")?,
            ),
            ("quit", [""]) => Step::Quit,
            _ => bail!(
                "--script: `{item}` is not a step (shot:PATH.png, resize:WxH, drag:DX:DY, \
                 pan:DX:DY, zoom:N, key:K, hold:SECONDS, panel:on|off, shot-ui:PATH.png, tf:PATH.json, \
                 tf-point:V:R:G:B:A, tf-save:PATH.json, slice:X:Y:Z, shot-slices:PREFIX, \
                 clip-box:X0:X1:Y0:Y1:Z0:Z1, clip-plane:NX:NY:NZ:D, \
                 ui-click:X:Y, ui-drag:X0:Y0:X1:Y1, quit)"
            ),
        };
        steps.push(step);
    }
    Ok(steps)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_parse_and_mistakes_are_named() {
        let s = parse("shot:a.png, resize:320x240,drag:10:-5,zoom:2,key:s,hold:0.5,quit")
            .expect("parses");
        assert_eq!(
            s,
            vec![
                Step::Shot("a.png".into()),
                Step::Resize(320, 240),
                Step::Gesture(Gesture::Orbit { dx: 10.0, dy: -5.0 }),
                Step::Gesture(Gesture::Zoom { notches: 2.0 }),
                Step::Key("s".into()),
                Step::Hold(std::time::Duration::from_millis(500)),
                Step::Quit
            ]
        );
        let s = parse("tf:a.json,tf-point:40:1:0.5:0:0.25,slice:3:4.5:6,shot-slices:out/s")
            .expect("parses");
        assert_eq!(
            s,
            vec![
                Step::Tf("a.json".into()),
                Step::TfPoint([40.0, 1.0, 0.5, 0.0, 0.25]),
                Step::Slice([3.0, 4.5, 6.0]),
                Step::ShotSlices("out/s".into()),
            ]
        );
        for bad in [
            "shot:a.exr",
            "resize:0x5",
            "drag:1",
            "key:x",
            "jump",
            "zoom:nan",
            "tf-point:10:1:0:0",
            "tf-point:10:1.5:0:0:1",
            "tf:a.txt",
            "slice:1:2",
        ] {
            let e = parse(bad).expect_err(bad).to_string();
            assert!(e.contains("--script"), "{bad}: {e}");
        }
    }
}
