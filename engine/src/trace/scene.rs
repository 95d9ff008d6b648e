//! The world the GPU tracer traces (docs/algorithms.md §14): what of a
//! [`World`] goes to the device for `glsl/trace_{scene,volume,surface}.glsl`
//! — its volumes back to back, primitives, materials, lights and image
//! settings — which shader variant it needs (the effect stages compiled in
//! only where the scene calls for them), and which worlds the GPU cannot
//! trace yet.
//!
//! Traced on the GPU: up to four volumes (shaded or not, with the CPU
//! tracer's empty-space skipping, iso-surfaces), planes, rectangles,
//! spheres and boxes, point and directional lights, shadow, reflection and
//! refraction rays, volume shadows (their shadow rays made by the new-ray
//! stage in bounded waves).

use crate::error::{Error, Result};
use crate::raycast::{tf_points, volume_params};
use flexblock_partition::BrickSource;
use flexblock_raytrace::scene::LightSpec;
use flexblock_raytrace::world::{Shape, World};
use flexblock_shaders::trace::consts::MAX_VOLUMES;
use flexblock_shaders::trace::{SceneHeader, SceneLight, SceneMaterial, SceneObject, VolumeSpan};
use flexblock_shaders::{RaycastParams, TfPoint};
use std::sync::Arc;

/// Which stages a scene's march pipeline compiles in (specialization
/// constants 3‥10 of `glsl/trace_walk.comp`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize)]
pub struct Variant {
    /// Some volume shades its samples.
    pub shading: bool,
    /// The scene has primitives or iso-surfaces.
    pub surfaces: bool,
    pub shadows: bool,
    pub reflection: bool,
    pub refraction: bool,
    /// Volumes in the scene (0‥4).
    pub volumes: u32,
    /// Some volume declares an iso-surface.
    pub iso: bool,
    /// Some volume's samples send shadow rays (and the new-ray stage runs).
    pub volume_shadows: bool,
}

impl Variant {
    /// The specialization constants of the march: START, PATHS, VOLUME,
    /// then the stages.
    pub fn constants(&self) -> [u32; 12] {
        let b = u32::from;
        [
            0,
            0,
            1,
            b(self.shading),
            b(self.surfaces),
            b(self.shadows),
            b(self.reflection),
            b(self.refraction),
            self.volumes,
            b(self.iso),
            b(self.volume_shadows),
            0,
        ]
    }

    /// The specialization constants of the variant's new-ray stage.
    pub fn new_ray_constants(&self) -> [u32; 12] {
        let mut c = self.constants();
        c[11] = 1;
        c
    }

    /// Names of the stages compiled in, for reports.
    pub fn names(&self) -> Vec<&'static str> {
        [
            (true, "march"),
            (self.shading, "shading"),
            (self.iso, "iso-surfaces"),
            (self.surfaces, "surfaces"),
            (self.shadows, "shadow-rays"),
            (self.reflection, "reflection-rays"),
            (self.refraction, "refraction-rays"),
            (self.volume_shadows, "volume-shadow-rays"),
        ]
        .into_iter()
        .filter_map(|(on, n)| on.then_some(n))
        .collect()
    }
}

/// The device copy of a world.
#[derive(Clone, Debug)]
pub struct SceneJob {
    /// One per volume (a zeroed one when there is none).
    pub params: Vec<RaycastParams>,
    /// Every volume's TF points and 8³ empty blocks, back to back.
    pub points: Vec<TfPoint>,
    pub blocks: Vec<u32>,
    /// The header without the frame's slot counts, and each volume's span.
    pub header: SceneHeader,
    pub spans: [VolumeSpan; MAX_VOLUMES],
    pub objects: Vec<SceneObject>,
    pub materials: Vec<SceneMaterial>,
    pub lights: Vec<SceneLight>,
    pub variant: Variant,
    /// Per volume, its bricks: the device pool's cells are read from them
    /// when fetched ([`super::cells::CellBricks`]).
    pub sources: Vec<Arc<dyn BrickSource>>,
}

/// `RaycastParams::image.w` flags of `glsl/trace_volume.glsl`.
const SKIP_EMPTY: u32 = 1;
const PASS_EMPTY: u32 = 2;

fn v4(v: glam::Vec3, w: f32) -> [f32; 4] {
    [v.x, v.y, v.z, w]
}

impl SceneJob {
    /// The GPU's view of `world`, or why it cannot trace it yet.
    pub fn of(world: &World) -> Result<Self> {
        let no = |what: &str| {
            Err(Error::Unsupported(format!(
                "the GPU tracer does not trace {what} yet (the CPU tracer does)"
            )))
        };
        if world.volumes.len() > MAX_VOLUMES {
            return no(&format!(
                "{} volumes (at most {MAX_VOLUMES})",
                world.volumes.len()
            ));
        }
        // Passing through empty cells is off with iso-surfaces (their
        // crossings need the values), as on the CPU.
        let any_iso = world.volumes.iter().any(|v| v.iso.is_some());
        let flags = if world.skip_empty {
            SKIP_EMPTY
                | if world.pass_empty_cells && !any_iso {
                    PASS_EMPTY
                } else {
                    0
                }
        } else {
            0
        };
        let mut job = SceneJob {
            params: Vec::new(),
            points: Vec::new(),
            blocks: Vec::new(),
            header: SceneHeader::default(),
            spans: [VolumeSpan::default(); MAX_VOLUMES],
            objects: Vec::new(),
            materials: Vec::new(),
            lights: Vec::new(),
            variant: Variant::default(),
            sources: Vec::new(),
        };
        for (i, v) in world.volumes.iter().enumerate() {
            let s = &v.settings;
            // Empty-space skipping as the world asks, on the same blocks.
            let (n, empty) = v.blocks.grid();
            let n = if empty.is_empty() { [0; 3] } else { n };
            // The ray casters' volume fields (the box is the volume's
            // bounds, values are in data units); samples at k·Δs.
            let mut params = volume_params(v.data.geometry(), [1.0, 0.0], &v.tf, s);
            params.forward[3] = world.step;
            params.image = [n[0], n[1], n[2], flags];
            let shaded = s.shading.is_some();
            job.spans[i].off = [
                job.points.len() as u32,
                0, // where the volume's pool slots start: set per frame
                job.blocks.len() as u32,
                u32::from(shaded),
            ];
            if let Some((value, material)) = v.iso {
                job.spans[i].iso = [value, material as f32, 1.0, 0.0];
            }
            job.spans[i].iso[3] = f32::from(u8::from(v.volume_shadows));
            job.variant.shading |= shaded;
            job.sources.push(v.bricks()?);
            job.params.push(params);
            job.points.extend(tf_points(&v.tf));
            job.blocks.extend(empty.iter().map(|&e| u32::from(e)));
        }
        if job.params.is_empty() {
            job.params.push(RaycastParams::default());
        }
        job.objects.extend(world.objects.iter().map(scene_object));
        for m in &world.scene.materials {
            job.materials.push(SceneMaterial {
                diffuse: [m.diffuse[0], m.diffuse[1], m.diffuse[2], m.specular],
                k: [m.shininess, m.reflect, m.transmit, m.ior],
            });
        }
        for l in &world.lights {
            let at = match l.spec {
                LightSpec::Point { position, .. } => [position[0], position[1], position[2], 1.0],
                LightSpec::Directional { direction, .. } => {
                    [direction[0], direction[1], direction[2], 0.0]
                }
            };
            job.lights.push(SceneLight {
                at,
                color: v4(l.color(), if l.casts_shadows() { 1.0 } else { 0.0 }),
            });
        }
        // Shadow requests a sample may make: one per shadow-casting light
        // per volume with volume shadows.
        let casting = world.lights.iter().filter(|l| l.casts_shadows()).count();
        let shadowed = world.volumes.iter().filter(|v| v.volume_shadows).count();
        let requests = casting * shadowed;
        let img = &world.scene.image;
        let b = img.background;
        job.header = SceneHeader {
            background: [b[0], b[1], b[2], img.ambient],
            misc: [
                img.throughput_cutoff,
                world.extent,
                world.step,
                requests as f32,
            ],
            counts: [
                job.objects.len() as u32,
                job.lights.len() as u32,
                world.volumes.len() as u32,
                img.max_depth,
            ],
            // The frame sets the rest.
            slots: [0, 0, world.image_size().0 * world.image_size().1, 0],
        };
        let e = world.effects;
        job.variant.surfaces = !world.objects.is_empty() || any_iso;
        job.variant.volumes = world.volumes.len() as u32;
        job.variant.iso = any_iso;
        job.variant.volume_shadows = requests > 0;
        job.variant.shadows = e.shadows && job.variant.surfaces;
        job.variant.reflection = e.reflection && job.variant.surfaces;
        job.variant.refraction = e.refraction && job.variant.surfaces;
        Ok(job)
    }
}

/// An object as the GPU tracer reads it: `info[0]` names the shape
/// (0 plane, 1 rectangle, 2 sphere, 3 box), `info[1]` its material.
fn scene_object(o: &flexblock_raytrace::world::Object) -> SceneObject {
    let material = o.material as u32;
    match o.shape {
        Shape::Plane { point, normal } => SceneObject {
            a: v4(point, 0.0),
            b: v4(normal, 0.0),
            c: [0.0; 4],
            info: [0, material, 0, 0],
        },
        Shape::Rectangle {
            corner,
            u,
            v,
            two_sided,
        } => SceneObject {
            a: v4(corner, 0.0),
            b: v4(u, 0.0),
            c: v4(v, 0.0),
            info: [1, material, u32::from(two_sided), 0],
        },
        Shape::Sphere { center, radius } => SceneObject {
            a: v4(center, radius),
            b: [0.0; 4],
            c: [0.0; 4],
            info: [2, material, 0, 0],
        },
        Shape::Box { min, max } => SceneObject {
            a: v4(min, 0.0),
            b: v4(max, 0.0),
            c: [0.0; 4],
            info: [3, material, 0, 0],
        },
    }
}
