//! Scene descriptions (docs/algorithms.md §10): plain records parsed from TOML,
//! built into tracer objects elsewhere, and the analysis of which effects a
//! scene actually calls for — "simulate only the effects a scene calls for".
//!
//! Every field is documented on its record; unknown fields are errors that
//! name the field.

use crate::{Error, Result};
use serde::Deserialize;
use std::path::Path;

/// A whole scene file.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub image: ImageSpec,
    pub camera: CameraSpec,
    #[serde(default)]
    pub volumes: Vec<VolumeSpec>,
    #[serde(default)]
    pub objects: Vec<ObjectSpec>,
    #[serde(default)]
    pub materials: Vec<MaterialSpec>,
    #[serde(default)]
    pub lights: Vec<LightSpec>,
}

/// Image size and ray limits.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageSpec {
    pub width: u32,
    pub height: u32,
    /// Most bounces (reflection/refraction generations) per eye ray, at
    /// most [`MAX_DEPTH`].
    #[serde(default = "default_depth")]
    pub max_depth: u32,
    /// Rays whose remaining throughput falls below this are not spawned,
    /// and a ray stops marching once its throughput times transmittance
    /// falls below it (early ray termination).
    #[serde(default = "default_cutoff")]
    pub throughput_cutoff: f32,
    /// Colour of rays that escape everything (linear RGB).
    #[serde(default)]
    pub background: [f32; 3],
    /// Ambient light on surfaces, as a fraction of their diffuse colour.
    #[serde(default = "default_ambient")]
    pub ambient: f32,
    /// Distance between volume samples, world units (default: half the
    /// smallest voxel of any volume).
    pub step: Option<f32>,
}

fn default_ambient() -> f32 {
    0.1
}

fn default_depth() -> u32 {
    5
}

/// The largest `max_depth` a scene may ask for. Past a few dozen bounces
/// a ray's throughput is far below any cut-off; the cap keeps a ray's
/// depth in the byte it is stored in, on the CPU and the GPU alike.
pub const MAX_DEPTH: u32 = 64;
fn default_cutoff() -> f32 {
    0.01
}

/// The camera, and an optional orbit for multi-frame runs.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub eye: [f32; 3],
    pub target: [f32; 3],
    #[serde(default = "default_up")]
    pub up: [f32; 3],
    /// Vertical field of view, degrees (perspective).
    #[serde(default = "default_fov")]
    pub fov_deg: f32,
    /// Degrees the eye turns about the target's vertical axis per frame.
    #[serde(default)]
    pub orbit_deg_per_frame: f32,
}

fn default_up() -> [f32; 3] {
    [0.0, 1.0, 0.0]
}
fn default_fov() -> f32 {
    40.0
}

/// A volume: where its data comes from, where it sits, how it looks.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeSpec {
    /// `procedural:demo:N`, `procedural:cloud:N:SEED`, a store directory,
    /// or a NIfTI/NRRD/VTI/raw file; relative paths are relative to the
    /// scene file.
    pub source: String,
    /// Raw files only: voxel counts `[x, y, z]`.
    pub dims: Option<[u32; 3]>,
    /// Raw files only: `u8`, `u16`, `i16` or `f32`.
    pub voxel: Option<String>,
    /// Raw files only: header bytes before the first voxel.
    #[serde(default)]
    pub offset: u64,
    /// Raw files only: `little` (default) or `big`.
    pub endian: Option<String>,
    /// Data range `[lo, hi]` a transfer function preset spreads over
    /// (default: the volume's own range).
    pub tf_range: Option<[f32; 2]>,
    /// World position of the volume box's centre.
    #[serde(default)]
    pub center: [f32; 3],
    /// World size of one voxel.
    #[serde(default = "one")]
    pub voxel_size: f32,
    /// Transfer function preset or JSON file (see the README).
    #[serde(default = "default_tf")]
    pub transfer_function: String,
    /// Phong-shade samples with gradient normals.
    #[serde(default)]
    pub shading: bool,
    /// Data value of a declared iso-surface that spawns secondary rays.
    pub iso_surface: Option<f32>,
    /// Material index used at the iso-surface (default 0).
    pub iso_material: Option<usize>,
    /// Opt-in: shadow rays from volume samples (expensive: one per light
    /// per visible sample); the sample keeps only its ambient share and the
    /// rest arrives through the shadow rays.
    #[serde(default)]
    pub volume_shadows: bool,
    /// Keep only the box `[[x0, x1], [y0, y1], [z0, z1]]`, in voxel
    /// coordinates of the volume (voxel `i`'s centre at `i`), as
    /// `render --clip-box`: samples outside are not taken, by any ray.
    pub clip_box: Option<[[f32; 2]; 3]>,
    /// Keep only voxel coordinates `u` with `n·u ≤ d`, given as
    /// `[nx, ny, nz, d]` (as `render --clip-plane`).
    pub clip_plane: Option<[f32; 4]>,
}

impl VolumeSpec {
    /// The iso-surface value and the material it uses (`iso_material`,
    /// default 0), when the volume declares one.
    pub fn iso(&self) -> Option<(f32, usize)> {
        self.iso_surface
            .map(|v| (v, self.iso_material.unwrap_or(0)))
    }
}

fn one() -> f32 {
    1.0
}
fn default_tf() -> String {
    "default".into()
}

/// A geometric primitive with a material index.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum ObjectSpec {
    /// An infinite plane through `point` with `normal`.
    Plane {
        point: [f32; 3],
        normal: [f32; 3],
        material: usize,
    },
    /// A rectangle: `corner` and two edge vectors. One-sided rectangles
    /// exist only for rays meeting their front (the side `edge_u × edge_v`
    /// points to); from behind they are not there.
    Rectangle {
        corner: [f32; 3],
        edge_u: [f32; 3],
        edge_v: [f32; 3],
        material: usize,
        #[serde(default = "yes")]
        two_sided: bool,
    },
    Sphere {
        center: [f32; 3],
        radius: f32,
        material: usize,
    },
    /// An axis-aligned box.
    Box {
        min: [f32; 3],
        max: [f32; 3],
        material: usize,
    },
}

impl ObjectSpec {
    fn material(&self) -> usize {
        match self {
            ObjectSpec::Plane { material, .. }
            | ObjectSpec::Rectangle { material, .. }
            | ObjectSpec::Sphere { material, .. }
            | ObjectSpec::Box { material, .. } => *material,
        }
    }
}

/// A surface material.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    /// Diffuse colour.
    #[serde(default = "grey")]
    pub diffuse: [f32; 3],
    /// Phong specular coefficient and exponent.
    #[serde(default)]
    pub specular: f32,
    #[serde(default = "default_shininess")]
    pub shininess: f32,
    /// Mirror reflectivity in [0, 1].
    #[serde(default)]
    pub reflect: f32,
    /// Transmission in [0, 1]; with `ior`, refraction.
    #[serde(default)]
    pub transmit: f32,
    #[serde(default = "default_ior")]
    pub ior: f32,
}

fn grey() -> [f32; 3] {
    [0.7; 3]
}
fn default_shininess() -> f32 {
    32.0
}
fn default_ior() -> f32 {
    1.5
}

/// A light.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum LightSpec {
    Point {
        position: [f32; 3],
        #[serde(default = "white")]
        color: [f32; 3],
        #[serde(default = "yes")]
        cast_shadows: bool,
    },
    Directional {
        direction: [f32; 3],
        #[serde(default = "white")]
        color: [f32; 3],
        #[serde(default = "yes")]
        cast_shadows: bool,
    },
}

fn white() -> [f32; 3] {
    [1.0; 3]
}
fn yes() -> bool {
    true
}

/// The effects a scene calls for; the tracer creates rays only of these
/// kinds (and the GPU will compile only these variants).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Effects {
    pub shadows: bool,
    pub reflection: bool,
    pub refraction: bool,
    pub volume_shading: bool,
    pub volume_shadows: bool,
}

impl Effects {
    /// True when only eye rays are needed (plain ray casting).
    pub fn eye_rays_only(&self) -> bool {
        !(self.shadows || self.reflection || self.refraction || self.volume_shadows)
    }

    /// Names of the effects on, for reports and metadata.
    pub fn names(&self) -> Vec<&'static str> {
        let mut v = Vec::new();
        for (on, n) in [
            (self.shadows, "shadows"),
            (self.reflection, "reflection"),
            (self.refraction, "refraction"),
            (self.volume_shading, "volume-shading"),
            (self.volume_shadows, "volume-shadows"),
        ] {
            if on {
                v.push(n);
            }
        }
        v
    }
}

impl SceneFile {
    /// Parses TOML text; `name` is used in messages.
    pub fn parse(text: &str, name: &str) -> Result<Self> {
        let s: SceneFile = toml::from_str(text).map_err(|e| Error::file(name, e))?;
        s.validate().map_err(|e| Error::file(name, e))?;
        Ok(s)
    }

    /// Reads and parses a scene file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::file(path, e))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Checks indices and ranges.
    pub fn validate(&self) -> Result<()> {
        check_image_size(self.image.width, self.image.height)?;
        for (i, o) in self.objects.iter().enumerate() {
            if o.material() >= self.materials.len() {
                return Err(Error::invalid(
                    "objects",
                    format!(
                        "object {i} uses material {} of {}",
                        o.material(),
                        self.materials.len()
                    ),
                ));
            }
        }
        for (i, m) in self.materials.iter().enumerate() {
            if !(0.0..=1.0).contains(&m.reflect)
                || !(0.0..=1.0).contains(&m.transmit)
                || m.reflect + m.transmit > 1.0
            {
                return Err(Error::invalid(
                    "materials",
                    format!("material {i}: reflect and transmit must lie in [0, 1] and sum to at most 1 (energy)"),
                ));
            }
            if m.transmit > 0.0 && !(m.ior.is_finite() && m.ior > 0.0) {
                return Err(Error::invalid(
                    "materials",
                    format!("material {i}: ior must be > 0"),
                ));
            }
        }
        if self.image.max_depth > MAX_DEPTH {
            return Err(Error::invalid(
                "image",
                format!(
                    "max_depth = {} is above the cap of {MAX_DEPTH}",
                    self.image.max_depth
                ),
            ));
        }
        for (i, v) in self.volumes.iter().enumerate() {
            if v.iso_material.is_some_and(|m| m >= self.materials.len()) {
                return Err(Error::invalid(
                    "volumes",
                    format!(
                        "volume {i}: iso_material {} of {} materials",
                        v.iso_material.unwrap_or(0),
                        self.materials.len()
                    ),
                ));
            }
            if let Some((_, m)) = v.iso() {
                if m >= self.materials.len() {
                    return Err(Error::invalid(
                        "volumes",
                        format!(
                            "volume {i}: iso_surface uses material {m} (iso_material, default 0) but the scene has {} materials: add [[materials]]",
                            self.materials.len()
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The effects this scene calls for:
    /// - shadows: some light casts shadows and something can be lit and
    ///   occluded (geometry, or a volume iso-surface);
    /// - reflection: some used material reflects, or transmits (a
    ///   transmitting surface can reflect totally internally);
    /// - refraction: some used material transmits;
    /// - volume shading: some volume asks for it;
    /// - volume shadows: some volume opts in, and a light casts shadows.
    pub fn effects(&self) -> Effects {
        let used: Vec<&MaterialSpec> = self
            .objects
            .iter()
            .map(|o| o.material())
            .chain(self.volumes.iter().filter_map(|v| v.iso().map(|i| i.1)))
            .filter_map(|m| self.materials.get(m))
            .collect();
        let casts = self.lights.iter().any(|l| match l {
            LightSpec::Point { cast_shadows, .. } | LightSpec::Directional { cast_shadows, .. } => {
                *cast_shadows
            }
        });
        let surfaces =
            !self.objects.is_empty() || self.volumes.iter().any(|v| v.iso_surface.is_some());
        Effects {
            shadows: casts && surfaces,
            reflection: used.iter().any(|m| m.reflect > 0.0 || m.transmit > 0.0),
            refraction: used.iter().any(|m| m.transmit > 0.0),
            volume_shading: self.volumes.iter().any(|v| v.shading),
            volume_shadows: casts && self.volumes.iter().any(|v| v.volume_shadows),
        }
    }
}

/// The largest image side and pixel count a scene may ask for: a frame
/// holds several f32 RGBA buffers of its pixels (16 bytes each), so
/// 8192² pixels is already about 1 GiB per buffer.
pub const MAX_IMAGE_SIDE: u32 = 16384;
pub const MAX_IMAGE_PIXELS: u64 = 8192 * 8192;

/// A clear error for an image size no frame can hold (instead of an
/// allocation that aborts the process), or a side of 0.
pub fn check_image_size(width: u32, height: u32) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::invalid(
            "image",
            "width and height must be at least 1",
        ));
    }
    if width > MAX_IMAGE_SIDE
        || height > MAX_IMAGE_SIDE
        || u64::from(width) * u64::from(height) > MAX_IMAGE_PIXELS
    {
        return Err(Error::invalid(
            "image",
            format!(
                "{width}x{height} is too large: at most {MAX_IMAGE_SIDE} pixels a side and {MAX_IMAGE_PIXELS} in all"
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scene asking for a million by a million pixels aborted the
    /// process on allocation (issue #28): now a clear error naming the
    /// file and the field.
    #[test]
    fn a_huge_image_is_refused_by_name() {
        let text = BASE
            .replace("width = 64", "width = 1000000")
            .replace("height = 48", "height = 1000000");
        let e = SceneFile::parse(&text, "big.toml")
            .expect_err("too large")
            .to_string();
        assert!(
            e.contains("big.toml") && e.contains("image") && e.contains("too large"),
            "{e}"
        );
        let ok = BASE
            .replace("width = 64", "width = 16384")
            .replace("height = 48", "height = 4096");
        assert!(SceneFile::parse(&ok, "ok.toml").is_ok());
    }

    const BASE: &str = r#"
        [image]
        width = 64
        height = 48
        [camera]
        eye = [0, 2, 8]
        target = [0, 0, 0]
    "#;

    fn scene(extra: &str) -> SceneFile {
        SceneFile::parse(&format!("{BASE}\n{extra}"), "test.toml").expect("parse")
    }

    #[test]
    fn effect_analysis_follows_the_scene() {
        let plain = scene("[[volumes]]\nsource = \"procedural:demo:32\"\n");
        assert!(plain.effects().eye_rays_only());
        assert_eq!(plain.effects(), Effects::default());
        let mirrors = scene(
            "[[materials]]\nreflect = 0.9\n[[objects]]\nkind = \"plane\"\npoint = [0, -1, 0]\nnormal = [0, 1, 0]\nmaterial = 0\n\
             [[lights]]\nkind = \"point\"\nposition = [0, 5, 0]\ncast_shadows = false\n",
        );
        let e = mirrors.effects();
        assert!(e.reflection && !e.shadows && !e.refraction, "{e:?}");
        let glass = scene(
            "[[materials]]\ntransmit = 0.8\nior = 1.33\n[[objects]]\nkind = \"sphere\"\ncenter = [0, 0, 0]\nradius = 1\nmaterial = 0\n\
             [[lights]]\nkind = \"directional\"\ndirection = [0, -1, 0]\n",
        );
        let e = glass.effects();
        assert!(e.refraction && e.shadows && e.reflection, "{e:?}");
        assert_eq!(e.names(), vec!["shadows", "reflection", "refraction"]);
        // A shadow-casting light with nothing to be lit makes no shadow rays.
        let lonely = scene("[[lights]]\nkind = \"point\"\nposition = [0, 5, 0]\n[[volumes]]\nsource = \"procedural:demo:8\"\nshading = true\n");
        let e = lonely.effects();
        assert!(!e.shadows && e.volume_shading && e.eye_rays_only(), "{e:?}");
        // An unused mirror material does not turn reflection on.
        let unused = scene("[[materials]]\nreflect = 1.0\n");
        assert!(!unused.effects().reflection);
    }

    #[test]
    fn bad_scenes_name_the_file_and_field() {
        let e = SceneFile::parse(&format!("{BASE}\n[[materials]]\nreflekt = 0.5\n"), "s.toml")
            .expect_err("typo")
            .to_string();
        assert!(e.contains("s.toml") && e.contains("reflekt"), "{e}");
        let e = SceneFile::parse(&format!("{BASE}\n[[objects]]\nkind = \"sphere\"\ncenter = [0,0,0]\nradius = 1\nmaterial = 3\n"), "s.toml")
            .expect_err("material index")
            .to_string();
        assert!(e.contains("material 3"), "{e}");
        let e = SceneFile::parse(
            &format!("{BASE}\n[[materials]]\nreflect = 0.7\ntransmit = 0.6\n"),
            "s.toml",
        )
        .expect_err("energy")
        .to_string();
        assert!(e.contains("energy"), "{e}");
    }
}
