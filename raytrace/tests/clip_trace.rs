//! Scenes' `clip_box` and `clip_plane` in the CPU tracer, against an
//! oracle that shares no clipping code: the same volume cropped to the
//! kept voxels and placed where they were. A volume's box reaches half a
//! voxel past its outer voxel centres, where samples clamp; so the clip's
//! faces are put half a voxel outside the kept voxels, and the whole
//! volume's voxel plane just outside each face is made a copy of the one
//! inside it: then a sample anywhere in the kept box has the same value in
//! both scenes. Samples sit at `k·Δs` along each ray whatever the volume,
//! so the two scenes take the same samples (only one within the cropped
//! box's tolerance of a face may differ).

use flexblock_partition::procedural;
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::scene::SceneFile;
use flexblock_raytrace::schedule::MaxWork;
use flexblock_raytrace::tracer::{Frame, QueueTracer, TraceOptions};
use flexblock_raytrace::world::World;
use std::path::Path;

const N: u32 = 24;

fn scene(source: &str, dims: [u32; 3], center: [f32; 3], clip: &str) -> String {
    format!(
        r#"
[image]
width = 48
height = 40
background = [0, 0, 0]
[camera]
eye = [38, 22, 50]
target = [0, 0, 0]
fov_deg = 40
[[volumes]]
source = "{source}"
dims = {dims:?}
voxel = "u8"
center = {center:?}
tf_range = [0, 255]
{clip}
"#
    )
}

fn trace(text: &str, dir: &Path) -> Frame {
    let s = SceneFile::parse(text, "clip.toml").expect("scene");
    let w = World::build(&s, dir).expect("world");
    let g = CellGrid::new(w.bounds, [2; 3]);
    QueueTracer::new(&w, g, TraceOptions::default())
        .trace(&w.camera(0, 0.0), &mut MaxWork)
        .expect("trace")
}

#[test]
fn a_clipped_volume_traces_as_the_volume_cropped_to_what_is_kept() {
    let dir = tempfile::tempdir().expect("tempdir");
    let v = procedural::demo(N);
    let values = v.scalar_values().expect("values");
    let mut raw: Vec<u8> = values.iter().map(|&x| x as u8).collect();
    // Kept voxels: x in [3, 17] (the box from 2.5, the plane x <= 17.5),
    // y in [2, 21], z in [6, 16].
    let (x, y, z) = ([3u32, 17], [2u32, 21], [6u32, 16]);
    let at = |i: u32, j: u32, k: u32| ((k * N + j) * N + i) as usize;
    for (axis, r) in [x, y, z].into_iter().enumerate() {
        for (outside, inside) in [(r[0] - 1, r[0]), (r[1] + 1, r[1])] {
            for a in 0..N {
                for b in 0..N {
                    let (o, i) = match axis {
                        0 => (at(outside, a, b), at(inside, a, b)),
                        1 => (at(a, outside, b), at(a, inside, b)),
                        _ => (at(a, b, outside), at(a, b, inside)),
                    };
                    raw[o] = raw[i];
                }
            }
        }
    }
    std::fs::write(dir.path().join("whole.raw"), &raw).expect("write");
    let mut crop = Vec::new();
    for k in z[0]..=z[1] {
        for j in y[0]..=y[1] {
            for i in x[0]..=x[1] {
                crop.push(raw[at(i, j, k)]);
            }
        }
    }
    std::fs::write(dir.path().join("crop.raw"), &crop).expect("write");
    // The whole volume's box is centred at 0, so voxel i sits at
    // i − (N − 1)/2; the crop's centre is its middle voxel's place.
    let mid = |r: [u32; 2]| (r[0] + r[1]) as f32 / 2.0 - (N - 1) as f32 / 2.0;
    let clipped = trace(
        &scene(
            "whole.raw",
            [N; 3],
            [0.0; 3],
            "clip_box = [[2.5, 23], [1.5, 21.5], [5.5, 16.5]]\nclip_plane = [1, 0, 0, 17.5]",
        ),
        dir.path(),
    );
    let dims = [x[1] - x[0] + 1, y[1] - y[0] + 1, z[1] - z[0] + 1];
    let cropped = trace(
        &scene("crop.raw", dims, [mid(x), mid(y), mid(z)], ""),
        dir.path(),
    );
    let whole = trace(&scene("whole.raw", [N; 3], [0.0; 3], ""), dir.path());
    let (rmse, max) = clipped.image.compare(&cropped.image).expect("compare");
    let (cut, _) = clipped.image.compare(&whole.image).expect("compare");
    println!(
        "clipped vs cropped: RMSE {rmse:.3e}, max {max:.3e}; clipped vs whole: RMSE {cut:.3e}"
    );
    assert!(rmse <= 1e-6, "clipped vs cropped: RMSE {rmse}");
    assert!(cut > 1e-2, "the clip removes something: RMSE {cut}");
    // A plane that keeps nothing leaves nothing to see.
    let none = trace(
        &scene("whole.raw", [N; 3], [0.0; 3], "clip_plane = [0, 0, 1, -1]"),
        dir.path(),
    );
    assert!(none.image.pixels.iter().all(|p| p[3] == 0.0), "all clipped");
}

#[test]
fn a_bad_clip_names_its_field() {
    let text = scene(
        "procedural:demo:8",
        [8; 3],
        [0.0; 3],
        "clip_box = [[4, 2], [0, 7], [0, 7]]",
    )
    .replace("dims = [8, 8, 8]\nvoxel = \"u8\"\n", "");
    let s = SceneFile::parse(&text, "bad.toml").expect("parses");
    let e = World::build(&s, Path::new(".")).expect_err("LO > HI");
    let msg = format!("{e:#}");
    assert!(
        msg.contains("clip_box") && msg.contains("volume 0"),
        "{msg}"
    );
}
