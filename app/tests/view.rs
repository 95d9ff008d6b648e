//! The viewer in a real window under Xvfb, as a subprocess (winit allows
//! one event loop per process, and parallel `xvfb-run -a` calls race, so
//! these tests run one at a time): the settled swapchain image, copied
//! before present, equals `flexblock render`'s PNG for the same camera
//! (≤ 1 LSB per channel) before and after a resize and a drag, bricks
//! stream in over several frames first, and the window closes with zero
//! validation messages.

use std::path::Path;
use std::process::Command;
use std::sync::Mutex;

static ONE_WINDOW_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A viewer test's turn at the display (held while the guard lives) and
/// its scratch directory.
fn one_window() -> (std::sync::MutexGuard<'static, ()>, tempfile::TempDir) {
    let one = ONE_WINDOW_AT_A_TIME
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    (one, tempfile::tempdir().expect("tempdir"))
}

fn flexblock() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_flexblock"));
    c.env("FLEXBLOCK_VALIDATION", "1");
    c
}

fn rgb(path: &Path) -> image::RgbImage {
    image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8()
}

/// Renders offscreen with `extra` arguments and returns the PNG.
fn render(dir: &Path, name: &str, extra: &[&str]) -> image::RgbImage {
    let exr = dir.join(format!("{name}.exr"));
    let out = flexblock()
        .arg("render")
        .args(extra)
        .arg("-o")
        .arg(&exr)
        .output()
        .expect("run render");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    rgb(&exr.with_extension("png"))
}

/// `prep` of the 64³ demo volume in 16³ bricks (with its levels) into
/// `dir/demo.store`.
fn demo_store(dir: &Path) -> std::path::PathBuf {
    let store = dir.join("demo.store");
    let out = flexblock()
        .args([
            "prep",
            "--demo-size",
            "64",
            "--brick",
            "16",
            "--nonzero",
            "--out",
        ])
        .arg(&store)
        .output()
        .expect("prep");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    store
}

fn max_lsb(a: &image::RgbImage, b: &image::RgbImage) -> u8 {
    assert_eq!(a.dimensions(), b.dimensions());
    a.as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| x.abs_diff(*y))
        .max()
        .unwrap_or(0)
}

#[test]
fn the_settled_window_shows_the_render_image_through_resize_and_drag() {
    let (_one, dir) = one_window();
    let d = dir.path();
    // 16³ bricks, at most 3 new per frame: the first view streams in over
    // several frames before it settles.
    let common = ["--shading", "--demo-size", "64", "--brick", "16"];
    let script = format!(
        "shot:{a},resize:200x150,shot:{b},drag:40:12,shot:{c},key:s,key:[,shot:{e},key:p,quit",
        a = d.join("a.png").display(),
        b = d.join("b.png").display(),
        c = d.join("c.png").display(),
        e = d.join("e.png").display()
    );
    let exr = d.join("v.exr");
    let exr_arg = exr.display().to_string();
    let extra = [
        "--output",
        &exr_arg,
        "--size",
        "160x128",
        "--stream-per-frame",
        "3",
        "--script",
        &script,
    ];
    let lines = view(d, &[&common[..], &extra[..]].concat());
    assert!(lines.iter().any(|v| v["event"] == "settled"));
    // The present path reads no image back: a frame's only image readback
    // is a screenshot of the window (4 bytes a texel), never the frame.
    let frames: Vec<&serde_json::Value> = lines.iter().filter(|v| v["frame"].is_u64()).collect();
    for v in &frames {
        let bytes = v["image_readback_bytes"]
            .as_u64()
            .expect("image_readback_bytes");
        let window = v["window"].as_array().expect("window");
        let texels = window[0].as_u64().expect("w") * window[1].as_u64().expect("h");
        assert!(
            bytes == 0 || bytes == texels * 4,
            "a frame was read back: {v}"
        );
    }
    assert!(frames.iter().any(|v| v["image_readback_bytes"] == 0));
    let streaming = lines.iter().filter(|v| v["quality"] == "streaming").count();
    assert!(
        streaming >= 2,
        "bricks arrived over several frames: {streaming} streaming frames"
    );

    let a = rgb(&d.join("a.png"));
    assert_eq!(a.dimensions(), (160, 128));
    let want = render(d, "ra", &[&common[..], &["--size", "160x128"]].concat());
    assert!(max_lsb(&a, &want) <= 1, "first view differs from render");
    assert!(
        a.pixels().any(|p| p.0 != [0, 0, 0]),
        "the view shows the volume"
    );

    let b = rgb(&d.join("b.png"));
    assert_eq!(b.dimensions(), (200, 150), "resized window");
    let want = render(d, "rb", &[&common[..], &["--size", "200x150"]].concat());
    assert!(max_lsb(&b, &want) <= 1, "resized view differs from render");

    // 0.25° per pixel: a drag of (40, 12) orbits by -10° azimuth, +3° elevation.
    let c = rgb(&d.join("c.png"));
    let want = render(
        d,
        "rc",
        &[
            &common[..],
            &["--size", "200x150", "--azimuth", "20", "--elevation", "23"],
        ]
        .concat(),
    );
    assert!(max_lsb(&c, &want) <= 1, "dragged view differs from render");
    assert!(max_lsb(&b, &c) > 1, "the drag changed the view");

    // Keys turn render's knobs: `s` shading off, `[` half the step.
    let e = rgb(&d.join("e.png"));
    let unshaded = [
        "--demo-size",
        "64",
        "--brick",
        "16",
        "--size",
        "200x150",
        "--azimuth",
        "20",
        "--elevation",
        "23",
        "--step",
        "0.25",
    ];
    let want = render(d, "re", &unshaded);
    assert!(
        max_lsb(&e, &want) <= 1,
        "keys s and [ differ from render's flags"
    );
    assert!(max_lsb(&c, &e) > 1, "the keys changed the view");
    // `p` saves the settled frame as EXR + PNG beside --output.
    let saved = rgb(&d.join("v-view-1.png"));
    assert!(d.join("v-view-1.exr").is_file());
    assert!(
        max_lsb(&saved, &e) <= 1,
        "the EXR screenshot is the window's image"
    );
}

/// Runs the viewer under Xvfb with `args`; returns its JSON lines after
/// checking it closed with zero validation messages.
fn view(dir: &Path, args: &[&str]) -> Vec<serde_json::Value> {
    let runtime = dir.join("xdg");
    std::fs::create_dir_all(&runtime).expect("runtime dir");
    // A viewer that stops reacting fails the test instead of hanging it.
    let out = Command::new("timeout")
        .args(["180", "xvfb-run", "-a", "-s", "-screen 0 640x480x24"])
        .arg(env!("CARGO_BIN_EXE_flexblock"))
        .arg("view")
        .args(args)
        .arg("--json")
        .env("FLEXBLOCK_VALIDATION", "1")
        .env("XDG_RUNTIME_DIR", &runtime)
        .output()
        .expect("xvfb-run (scripts/setup.sh installs xvfb)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "viewer failed:\n{stderr}\n{stdout}");
    assert!(
        !stderr.contains("leak detected"),
        "GPU memory leaked:\n{stderr}"
    );
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let closed = lines
        .iter()
        .find(|v| v["event"] == "closed")
        .unwrap_or_else(|| panic!("no closed event:\n{stdout}\n{stderr}"));
    assert_eq!(closed["validation"], true, "{closed}");
    assert_eq!(closed["validation_messages"], 0, "{stderr}");
    lines
}

/// The lake scene in the window with `--tracer TRACER` equals the first
/// frame of `flexblock trace` with `trace_args` (≤ 1 LSB); the window's
/// JSON lines.
fn lake_window_equals_trace(d: &Path, tracer: &str, trace_args: &[&str]) -> Vec<serde_json::Value> {
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/scenes/lake.toml");
    let shot = d.join(format!("lake-{tracer}.png"));
    let script = format!("shot:{},quit", shot.display());
    let lines = view(
        d,
        &[
            "--scene", scene, "--tracer", tracer, "--size", "96x80", "--script", &script,
        ],
    );
    let out_dir = d.join(format!("trace-{tracer}"));
    let out = flexblock()
        .args(["trace", scene, "--size", "96x80"])
        .args(trace_args)
        .arg("--output")
        .arg(&out_dir)
        .output()
        .expect("run trace");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want = rgb(&out_dir.join("lake/frame_000.png"));
    assert!(
        max_lsb(&rgb(&shot), &want) <= 1,
        "the window ({tracer}) differs from trace {trace_args:?}"
    );
    lines
}

#[test]
fn ray_tracing_in_the_window_equals_trace_and_the_ray_caster() {
    let (_one, dir) = one_window();
    let d = dir.path();
    // A scene: the window shows `flexblock trace`'s first frame.
    let lines = lake_window_equals_trace(d, "cpu", &[]);
    assert!(lines
        .iter()
        .any(|v| v["mode"] == "trace" && v["stats"]["shadow_rays"].as_u64() > Some(0)));

    // `t` on a volume: the CPU tracer over the same data, TF and camera
    // gives the ray caster's image (two independent integrators).
    let (cast, traced) = (d.join("cast.png"), d.join("traced.png"));
    let script = format!(
        "shot:{},key:t,shot:{},quit",
        cast.display(),
        traced.display()
    );
    let lines = view(
        d,
        &[
            "--shading",
            "--demo-size",
            "64",
            "--size",
            "120x96",
            "--script",
            &script,
        ],
    );
    let settled_mode = |m: &str| {
        lines
            .iter()
            .any(|v| v["event"] == "settled" && v["mode"] == m)
    };
    assert!(settled_mode("cast") && settled_mode("trace"));
    let (a, b) = (rgb(&cast), rgb(&traced));
    assert!(a.pixels().any(|p| p.0 != [0, 0, 0]));
    assert!(
        max_lsb(&a, &b) <= 2,
        "ray traced and ray cast differ by {}",
        max_lsb(&a, &b)
    );
}

#[test]
fn without_a_display_the_viewer_says_how_to_get_one() {
    let (_one, _dir) = one_window();
    let out = flexblock()
        .args(["view", "--script", "quit"])
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .expect("run view");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("xvfb-run"), "{err}");
}

#[test]
fn a_bad_script_is_refused_before_any_window_opens() {
    let out = flexblock()
        .args(["view", "--script", "shot:a.exr"])
        .env_remove("DISPLAY")
        .output()
        .expect("run view");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--script") && err.contains(".png"), "{err}");
}

/// `view` of a store with levels renders `--lod auto` by default: frames
/// are presented while the bricks the rays asked for stream in (a few
/// per frame under a small `--stream-bytes`), and the settled window
/// equals `render --lod auto`'s converged PNG (≤ 1 LSB); the title names
/// the level mix. `--stream-per-frame` there is an error naming
/// `--stream-bytes`.
#[test]
fn the_viewer_streams_levels_of_detail_and_settles_on_the_converged_render() {
    let (_one, dir) = one_window();
    let d = dir.path();
    let store = demo_store(d);
    let store_arg = store.display().to_string();
    // 2M: about 260 slots, so that only levels 1 and 2 are pinned (a
    // sixteenth of the pool) and level 0 streams.
    let common = [
        "--store",
        &store_arg,
        "--shading",
        "--size",
        "160x128",
        "--device-memory",
        "2M",
    ];
    let script = format!("shot:{},quit", d.join("a.png").display());
    // 16³ bricks of u8 with their apron: 8000 bytes; 20K streams two a frame.
    let extra = ["--stream-bytes", "20K", "--script", &script];
    let lines = view(d, &[&common[..], &extra[..]].concat());
    let frames: Vec<&serde_json::Value> = lines.iter().filter(|v| v["frame"].is_u64()).collect();
    let streaming: Vec<&&serde_json::Value> = frames
        .iter()
        .filter(|v| v["stats"]["converged"] == false)
        .collect();
    assert!(
        streaming.len() >= 2,
        "frames were presented before every wanted brick was resident: {} of {}",
        streaming.len(),
        frames.len()
    );
    assert!(frames
        .iter()
        .all(|v| v["stats"]["levels_sampled"].is_array()));
    let settled = lines
        .iter()
        .find(|v| v["event"] == "settled")
        .expect("settled");
    assert_eq!(settled["stats"]["converged"], true, "{settled}");
    let a = rgb(&d.join("a.png"));
    let want = render(d, "auto", &[&common[..], &["--lod", "auto"]].concat());
    assert!(
        max_lsb(&a, &want) <= 1,
        "the settled window differs from render --lod auto"
    );
    assert!(
        a.pixels().any(|p| p.0 != [0, 0, 0]),
        "the view shows the volume"
    );
    // --stream-per-frame is --lod N's.
    let out = Command::new("timeout")
        .args(["60", "xvfb-run", "-a", "-s", "-screen 0 640x480x24"])
        .arg(env!("CARGO_BIN_EXE_flexblock"))
        .args([
            "view",
            "--store",
            &store_arg,
            "--stream-per-frame",
            "3",
            "--script",
            "quit",
        ])
        .env("XDG_RUNTIME_DIR", d.join("xdg"))
        .output()
        .expect("xvfb-run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--stream-bytes"), "{err}");
}

/// The panel (egui over the volume): a control point dragged with
/// `ui-drag` moves by the dragged amount in the saved transfer function
/// (`tf-save:`), and the settled window with the panel off equals
/// `render --tf SAVED` (≤ 1 LSB, both at `--lod auto`); screenshots
/// (`shot:`) never hold the panel, `shot-ui:` does; the panel's histogram
/// is the manifest's (`info --json`'s `value_histogram`); no validation
/// messages.
#[test]
fn the_panel_edits_the_transfer_function_over_the_histogram() {
    let (_one, dir) = one_window();
    let d = dir.path();
    let store = demo_store(d);
    let store_arg = store.display().to_string();
    let common = ["--store", &store_arg, "--shading", "--size", "320x240"];
    // Where the editor draws (the same layout in every run of this size).
    let lines = view(d, &[&common[..], &["--script", "quit"][..]].concat());
    let hist = lines
        .iter()
        .find(|v| v["event"] == "panel")
        .expect("the panel opened");
    let info = flexblock()
        .args(["info", "--json"])
        .arg(&store)
        .output()
        .expect("info");
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).expect("info JSON");
    assert_eq!(hist["histogram"]["bins"], info["value_histogram"]["bins"]);
    assert_eq!(hist["histogram"]["min"], info["value_histogram"]["min"]);
    let layout = lines
        .iter()
        .rev()
        .find_map(|v| v.get("panel").filter(|p| p.is_object()))
        .expect("a frame with the panel")
        .clone();
    let point = &layout["points"][3];
    let (x, y) = (point[0].as_f64().expect("x"), point[1].as_f64().expect("y"));
    let (dx, dy) = (30.0, -20.0);
    let saved = d.join("tf.json");
    let script = format!(
        "shot:{a},ui-drag:{x}:{y}:{x1}:{y1},tf-save:{tf},shot-ui:{b},panel:off,shot:{c},quit",
        a = d.join("a.png").display(),
        b = d.join("b.png").display(),
        c = d.join("c.png").display(),
        tf = saved.display(),
        x1 = x + dx,
        y1 = y + dy,
    );
    let lines = view(d, &[&common[..], &["--script", &script][..]].concat());
    assert!(lines.iter().any(|v| v["event"] == "settled"));
    // The dragged point moved by the drag, in the plot's units.
    let before = flexblock_raytrace::TransferFunction::preset(
        "default",
        info["min"].as_f64().unwrap_or(0.0) as f32,
        info["max"].as_f64().unwrap_or(255.0) as f32,
    )
    .expect("preset");
    let after = flexblock_raytrace::TransferFunction::load(&saved).expect("saved TF");
    let plot = &layout["plot"];
    let range = &layout["range"];
    let span = range[1].as_f64().expect("hi") - range[0].as_f64().expect("lo");
    let dv = dx / plot[2].as_f64().expect("w") * span;
    let da = -dy / plot[3].as_f64().expect("h");
    let (p0, p1) = (&before.points[3], &after.points[3]);
    assert!(
        (f64::from(p1.value - p0.value) - dv).abs() < 0.05 * dv.abs(),
        "value {} -> {} (dragged {dv})",
        p0.value,
        p1.value
    );
    assert!(
        (f64::from(p1.rgba[3] - p0.rgba[3]) - da).abs() < 0.05 * da.abs(),
        "opacity {} -> {} (dragged {da})",
        p0.rgba[3],
        p1.rgba[3]
    );
    let saved_arg = saved.display().to_string();
    let a = rgb(&d.join("a.png"));
    let want = render(d, "before", &[&common[..], &["--lod", "auto"]].concat());
    assert!(max_lsb(&a, &want) <= 1, "a screenshot holds no panel");
    let c = rgb(&d.join("c.png"));
    let edited = render(
        d,
        "edited",
        &[&common[..], &["--lod", "auto", "--tf", &saved_arg]].concat(),
    );
    assert!(
        max_lsb(&c, &edited) <= 1,
        "the edited window differs from render --tf SAVED"
    );
    assert!(max_lsb(&a, &c) > 1, "the edit changed the image");
    let b = rgb(&d.join("b.png"));
    assert!(max_lsb(&b, &c) > 1, "shot-ui holds the panel");
    // A click on the plot away from the points adds one there.
    let (px, py) = (
        plot[0].as_f64().expect("x") + 0.2 * plot[2].as_f64().expect("w"),
        plot[1].as_f64().expect("y") + 0.25 * plot[3].as_f64().expect("h"),
    );
    let added = d.join("added.json");
    let script = format!("ui-click:{px}:{py},tf-save:{},quit", added.display());
    view(d, &[&common[..], &["--script", &script][..]].concat());
    let with_point = flexblock_raytrace::TransferFunction::load(&added).expect("saved TF");
    assert_eq!(
        with_point.points.len(),
        before.points.len() + 1,
        "one point added"
    );
    let want_value = range[0].as_f64().expect("lo") + 0.2 * span;
    assert!(
        with_point
            .points
            .iter()
            .any(|p| (f64::from(p.value) - want_value).abs() < 0.01 * span
                && (f64::from(p.rgba[3]) - 0.75).abs() < 0.02),
        "a point at value {want_value}, opacity 0.75: {:?}",
        with_point.points
    );
}

/// Clipping in the window: the script's `clip-box:` and `clip-plane:`
/// (the panel's clip box does the same) give the image `render
/// --clip-box --clip-plane` makes (≤ 1 LSB), and the panel offers the box.
#[test]
fn clipping_in_the_window_equals_render() {
    let (_one, dir) = one_window();
    let d = dir.path();
    let store = demo_store(d);
    let store_arg = store.display().to_string();
    let common = ["--store", &store_arg, "--shading", "--size", "200x160"];
    let script = format!(
        "clip-box:6.5:40:0:63:9.25:50,clip-plane:1:1:0:70,shot:{a},quit",
        a = d.join("a.png").display()
    );
    let lines = view(d, &[&common[..], &["--script", &script][..]].concat());
    let settled = lines
        .iter()
        .rev()
        .find(|v| v["event"] == "settled")
        .expect("settled");
    assert!(settled["panel"].is_object(), "the panel was on");
    let a = rgb(&d.join("a.png"));
    let clipped = [
        "--lod",
        "auto",
        "--clip-box",
        "6.5:40,0:63,9.25:50",
        "--clip-plane",
        "1,1,0,70",
    ];
    let want = render(d, "clipped", &[&common[..], &clipped[..]].concat());
    assert!(
        max_lsb(&a, &want) <= 1,
        "the clipped window differs from render"
    );
    let whole = render(d, "whole", &[&common[..], &["--lod", "auto"][..]].concat());
    assert!(max_lsb(&a, &whole) > 1, "the clip changed the image");
}

/// The sRGB encoding of a linear value as an 8-bit PNG holds it (the
/// test's own, apart from the engine's).
fn srgb8(linear: f32) -> u8 {
    let v = linear.clamp(0.0, 1.0);
    let s = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// The last frame's panel layout of a viewer run.
fn last_layout(lines: &[serde_json::Value]) -> serde_json::Value {
    lines
        .iter()
        .rev()
        .find_map(|v| v.get("panel").filter(|p| p.is_object()))
        .expect("a frame with the panel")
        .clone()
}

/// The centre of a widget's rectangle in the layout, in window pixels.
fn centre(layout: &serde_json::Value, widget: &str) -> (f64, f64) {
    let r = &layout["widgets"][widget];
    let f = |i: usize| {
        r[i].as_f64()
            .unwrap_or_else(|| panic!("{widget}: {layout}"))
    };
    (f(0) + 0.5 * f(2), f(1) + 0.5 * f(3))
}

/// Slice views and the editor's other controls on a raw volume (its
/// histogram computed when it is opened): the axial, coronal and sagittal
/// slices through the crosshair equal the volume's slices under the
/// transfer function, computed here from the file (≤ 1 LSB); `tf:` and
/// `tf-point:` load and set points; a selected point is deleted with the
/// panel's button; a ParaView colormap recolours the function and keeps
/// its opacity.
#[test]
fn slices_equal_the_volume_and_the_editor_deletes_recolours_and_loads() {
    let (_one, dir) = one_window();
    let d = dir.path();
    let (nx, ny, nz) = (40u32, 36u32, 30u32);
    let value = |x: u32, y: u32, z: u32| ((x * 5 + y * 3 + z * 7) % 200) as u8;
    let mut raw = Vec::new();
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                raw.push(value(x, y, z));
            }
        }
    }
    let vol = d.join("v.raw");
    std::fs::write(&vol, &raw).expect("raw");
    let tf_path = d.join("tf.json");
    std::fs::write(
        &tf_path,
        r#"{"name": "t", "points": [
            {"value": 0, "rgba": [0.0, 0.1, 0.9, 0.0]},
            {"value": 80, "rgba": [0.9, 0.3, 0.1, 0.2]},
            {"value": 140, "rgba": [0.2, 0.9, 0.3, 0.4]},
            {"value": 200, "rgba": [1.0, 1.0, 0.8, 0.8]}]}"#,
    )
    .expect("tf");
    let tf = flexblock_raytrace::TransferFunction::load(&tf_path).expect("tf");
    let (vol_arg, tf_arg) = (vol.display().to_string(), tf_path.display().to_string());
    let common = [
        &vol_arg[..],
        "--dims",
        "40x36x30",
        "--voxel",
        "u8",
        "--tf",
        &tf_arg,
        "--tf-range",
        "0:200",
        "--size",
        "360x480",
    ];
    let (c, prefix) = ([11u32, 23, 7], d.join("s"));
    let script = format!(
        "tf-point:100:1:0:0:0.5,tf-save:{},tf:{tf_arg},slice:{}:{}:{},shot-slices:{},quit",
        d.join("with.json").display(),
        c[0],
        c[1],
        c[2],
        prefix.display(),
    );
    let lines = view(d, &[&common[..], &["--script", &script][..]].concat());
    let hist = lines.iter().find(|v| v["event"] == "panel").expect("panel");
    let bins = hist["histogram"]["bins"]
        .as_array()
        .expect("a histogram for a volume file");
    let total: u64 = bins.iter().map(|b| b.as_u64().expect("count")).sum();
    assert_eq!(total, u64::from(nx * ny * nz), "every voxel counted");
    // Axial: x across, y down at z; coronal: x across, z up at y;
    // sagittal: y across, z up at x.
    let colour = |v: u8| tf.eval(f32::from(v)).map(srgb8);
    type Slice<'a> = (&'a str, u32, u32, Box<dyn Fn(u32, u32) -> u8 + 'a>);
    let slices: [Slice<'_>; 3] = [
        ("axial", nx, ny, Box::new(|i, j| value(i, j, c[2]))),
        (
            "coronal",
            nx,
            nz,
            Box::new(|i, j| value(i, c[1], nz - 1 - j)),
        ),
        (
            "sagittal",
            ny,
            nz,
            Box::new(|i, j| value(c[0], i, nz - 1 - j)),
        ),
    ];
    for (name, w, h, at) in slices {
        let got = rgb(&d.join(format!("s-{name}.png")));
        assert_eq!(got.dimensions(), (w, h), "{name}");
        for j in 0..h {
            for i in 0..w {
                let want = colour(at(i, j));
                let px = got.get_pixel(i, j).0;
                for ch in 0..3 {
                    assert!(
                        px[ch].abs_diff(want[ch]) <= 1,
                        "{name} ({i}, {j}): {px:?} vs {want:?}"
                    );
                }
            }
        }
    }
    let with = flexblock_raytrace::TransferFunction::load(&d.join("with.json")).expect("saved");
    assert_eq!(with.points.len(), 5, "tf-point added one");
    assert!(with
        .points
        .iter()
        .any(|p| p.value == 100.0 && p.rgba == [1.0, 0.0, 0.0, 0.5]));
    // Select point 2 with a click (where the last frame, with `tf:` back
    // to the file's function, drew it), then delete it with the button.
    let layout = last_layout(&lines);
    let p2 = &layout["points"][2];
    let (x, y) = (p2[0].as_f64().expect("x"), p2[1].as_f64().expect("y"));
    let lines = view(
        d,
        &[
            &common[..],
            &["--script", &format!("ui-click:{x}:{y},quit")][..],
        ]
        .concat(),
    );
    let selected = last_layout(&lines);
    assert_eq!(selected["selected"], 2, "the click selected point 2");
    let (dx, dy) = centre(&selected, "delete");
    let (jx, jy) = centre(&selected, "colormap:Jet");
    let (deleted, jet) = (d.join("deleted.json"), d.join("jet.json"));
    let script = format!(
        "ui-click:{x}:{y},ui-click:{dx}:{dy},tf-save:{},tf:{},ui-click:{jx}:{jy},tf-save:{},quit",
        deleted.display(),
        tf_arg,
        jet.display()
    );
    view(d, &[&common[..], &["--script", &script][..]].concat());
    let after = flexblock_raytrace::TransferFunction::load(&deleted).expect("saved");
    let mut want = tf.points.clone();
    want.remove(2);
    assert_eq!(after.points, want, "point 2 deleted");
    let jet_tf = flexblock_raytrace::TransferFunction::load(&jet).expect("saved");
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/colormaps/paraview.json"),
        )
        .expect("colormaps"),
    )
    .expect("JSON");
    let map =
        flexblock_raytrace::paraview::from_preset(&json, Some("Jet"), 0.0, 200.0).expect("Jet");
    for k in 0..=200 {
        let v = k as f32;
        let (got, c, a) = (jet_tf.eval(v), map.eval(v), tf.eval(v));
        for ch in 0..3 {
            assert!(
                (got[ch] - c[ch]).abs() < 1e-4,
                "Jet colour at {v}: {got:?} {c:?}"
            );
        }
        assert!(
            (got[3] - a[3]).abs() < 1e-4,
            "opacity kept at {v}: {got:?} {a:?}"
        );
    }
}

/// The GPU tracer in the window (`--tracer gpu`): a scene's window equals
/// `trace --gpu`'s first frame (≤ 1 LSB), the title and the JSON name the
/// tracer; `t` on a volume traces it on the GPU too; `--tracer auto`
/// settles on one of the two and says which.
#[test]
fn the_gpu_tracer_draws_the_window_as_trace_gpu() {
    let (_one, dir) = one_window();
    let d = dir.path();
    let lines = lake_window_equals_trace(d, "gpu", &["--gpu"]);
    let settled: Vec<_> = lines.iter().filter(|v| v["event"] == "settled").collect();
    assert!(!settled.is_empty());
    assert!(
        settled.iter().all(|v| v["stats"]["tracer"] == "gpu"),
        "{settled:?}"
    );
    // `t` on a volume, on the GPU; auto says which tracer it chose.
    for choice in ["gpu", "auto"] {
        let traced = d.join(format!("traced-{choice}.png"));
        let script = format!("key:t,shot:{},quit", traced.display());
        let lines = view(
            d,
            &[
                "--demo-size",
                "48",
                "--tracer",
                choice,
                "--size",
                "80x64",
                "--script",
                &script,
            ],
        );
        let t = lines
            .iter()
            .rev()
            .find(|v| v["event"] == "settled" && v["mode"] == "trace")
            .expect("a settled traced frame");
        let used = t["stats"]["tracer"].as_str().expect("tracer named");
        assert!(
            used == "gpu" || (choice == "auto" && used == "cpu"),
            "{choice}: {t}"
        );
        assert!(
            rgb(&traced).pixels().any(|p| p.0 != [0, 0, 0]),
            "{choice}: something is seen"
        );
    }
}
