//! The volume the GPU tracer's march stage samples (ALGORITHMS.md §14):
//! what of a [`World`] goes to the device for `trace_volume.glsl`, which
//! worlds the stage can trace yet, and the finishing of the marched rays.
//!
//! The stage covers scenes of one volume without iso-surfaces, volume
//! shadows or geometry: eye rays march their samples cell by cell on the
//! GPU — jumping over the CPU tracer's empty 8³ blocks and passing through
//! cells where all their samples are empty, as the world asks — and each
//! ray's end (early termination or leaving the box) is
//! deposited on the host by the CPU tracer's own `finish`, in ray order.
//! Iso-surfaces, surfaces, shadow / reflection / refraction rays and a GPU
//! deposit stage come next; a world that needs them is refused, naming
//! what, rather than traced wrongly.

use crate::error::{Error, Result};
use crate::raycast::{tf_points, volume_params};
use flexblock_raytrace::tracer::kernel::{finish, Out};
use flexblock_raytrace::world::World;
use flexblock_shaders::{RaycastParams, TfPoint};

use super::rays::RayStreams;

/// The device copy of a world's volume for the march stage.
#[derive(Clone, Debug)]
pub struct VolumeJob {
    pub params: RaycastParams,
    pub points: Vec<TfPoint>,
    pub values: Vec<f32>,
    /// Per 8³ block, 1 when no sample in it can be visible (the CPU
    /// tracer's empty blocks).
    pub blocks: Vec<u32>,
    /// Samples are shaded (the volume's settings ask for it).
    pub shading: bool,
}

/// `RaycastParams::image.w` flags of `glsl/trace_volume.glsl`.
const SKIP_EMPTY: u32 = 1;
const PASS_EMPTY: u32 = 2;

impl VolumeJob {
    /// The march stage's view of `world`, or why it cannot trace it yet.
    pub fn of(world: &World) -> Result<Self> {
        let no = |what: &str| {
            Err(Error::Unsupported(format!(
                "the GPU tracer does not trace {what} yet (the CPU tracer does)"
            )))
        };
        let [v] = world.volumes.as_slice() else {
            return no(&format!("{} volumes (one only)", world.volumes.len()));
        };
        if !world.objects.is_empty() {
            return no("geometry");
        }
        if v.iso.is_some() {
            return no("iso-surfaces");
        }
        if v.volume_shadows {
            return no("volume shadows");
        }
        let s = &v.settings;
        // Empty-space skipping as the world asks, on the same blocks.
        let (n, empty) = v.blocks.grid();
        let n = if empty.is_empty() { [0; 3] } else { n };
        let flags = if world.skip_empty {
            SKIP_EMPTY
                | if world.pass_empty_cells {
                    PASS_EMPTY
                } else {
                    0
                }
        } else {
            0
        };
        // The ray casters' volume fields (the box is the volume's bounds,
        // values are in data units); the samples lie at k·Δs of the world.
        let mut params = volume_params(v.data.geometry(), [1.0, 0.0], &v.tf, s);
        params.forward[3] = world.step;
        params.image = [n[0], n[1], n[2], flags];
        Ok(Self {
            params,
            points: tf_points(&v.tf),
            values: v.data.values().to_vec(),
            blocks: empty.iter().map(|&e| u32::from(e)).collect(),
            shading: s.shading.is_some(),
        })
    }
}

/// What the marched rays add to the image: each ray's end as the CPU
/// tracer's `finish` makes it (opaque enough: no background; otherwise it
/// left the box: the background behind what it gathered), in ray order.
pub fn finish_marched(world: &World, rays: &RayStreams) -> Out {
    let mut out = Out::new(false);
    for i in 0..rays.len() {
        let (_, r) = rays.unpack(i);
        let escaped = r.alpha < r.alpha_stop;
        finish(world, &r, escaped, false, &mut out);
    }
    out
}
