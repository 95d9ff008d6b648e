//! Scenes the tracers' tests share: the CPU tracer's tests and the GPU
//! tracer's tests (its oracle being the CPU tracer) trace the same texts.

/// Two volumes (one with a glass iso-surface) in front of a mirror over a
/// reflecting floor, a glass sphere, a diffuse box, a shadow-casting point light and a dim
/// directional light.
pub const MIXED: &str = r#"
[image]
width = 40
height = 32
max_depth = 4
[camera]
eye = [30, 14, 52]
target = [0, 0, 0]
fov_deg = 45
[[volumes]]
source = "procedural:demo:24"
shading = true
[[volumes]]
source = "procedural:cloud:16:7"
center = [6, 4, -2]
iso_surface = 90
iso_material = 1
[[materials]]
diffuse = [0.8, 0.8, 0.9]
reflect = 0.7
[[materials]]
diffuse = [0.9, 0.5, 0.3]
specular = 0.4
transmit = 0.6
reflect = 0.1
ior = 1.45
[[materials]]
diffuse = [0.3, 0.6, 0.3]
[[objects]]
kind = "rectangle"
corner = [-20, -20, -16]
edge_u = [40, 0, 0]
edge_v = [0, 40, 0]
material = 0
[[objects]]
kind = "plane"
point = [0, -14, 0]
normal = [0, 1, 0]
material = 0
[[objects]]
kind = "sphere"
center = [-4, 2, 6]
radius = 5
material = 1
[[objects]]
kind = "box"
min = [8, -13, 4]
max = [12, -9, 8]
material = 2
[[lights]]
kind = "point"
position = [20, 40, 30]
[[lights]]
kind = "directional"
direction = [-1, -2, -0.5]
color = [0.3, 0.3, 0.4]
"#;

/// Two facing mirrors with the eye between them looking straight at one,
/// and a small cloud between: every eye ray bounces exactly `depth` times.
pub fn parallel_mirrors(depth: u32) -> String {
    format!(
        r#"
[image]
width = 3
height = 3
max_depth = {depth}
throughput_cutoff = 0.0
[camera]
eye = [0, 0, 0]
target = [0, 0, -1]
fov_deg = 1
[[volumes]]
source = "procedural:cloud:8:3"
center = [0, 0, -4]
[[materials]]
reflect = 0.9
[[objects]]
kind = "plane"
point = [0, 0, -10]
normal = [0, 0, 1]
material = 0
[[objects]]
kind = "plane"
point = [0, 0, 10]
normal = [0, 0, -1]
material = 0
"#
    )
}

/// A 16³ cloud seen from +z, ambient 0.2, under transfer function `tf`,
/// volume shadows as asked: the image, camera and volume of the volume-
/// shadow scenes; lights (and objects) follow.
pub fn cloud_volume(size: u32, tf: &str, volume_shadows: bool) -> String {
    format!(
        r#"
[image]
width = {size}
height = {size}
ambient = 0.2
[camera]
eye = [0, 0, 40]
target = [0, 0, 0]
[[volumes]]
source = "procedural:cloud:16:5"
transfer_function = "{tf}"
volume_shadows = {volume_shadows}
"#
    )
}

/// A cloud lit from above by a point light, with an opaque slab that can
/// hang between them; the camera sees the cloud, not the slab.
pub fn cloud(volume_shadows: bool, slab: bool, casts: bool) -> String {
    let mut text = cloud_volume(32, "ramp", volume_shadows);
    text.push_str(&format!(
        "[[materials]]\ndiffuse = [0.5, 0.5, 0.5]\n\
         [[lights]]\nkind = \"point\"\nposition = [0, 60, 0]\ncast_shadows = {casts}\n"
    ));
    if slab {
        text.push_str(
            "[[objects]]\nkind = \"box\"\nmin = [-20, 30, -20]\nmax = [20, 31, 20]\nmaterial = 0\n",
        );
    }
    text
}

/// A unit glass sphere at the origin (reflect 0.1, transmit 0.6, ior 1.5),
/// to follow a scene's `[image]` and `[camera]`.
pub const GLASS_SPHERE: &str = r#"
[[materials]]
reflect = 0.1
transmit = 0.6
ior = 1.5
[[objects]]
kind = "sphere"
center = [0, 0, 0]
radius = 1
material = 0
"#;
