//! Level-of-detail frames over render nodes: each node has its own
//! [`LodRenderer`] (its share of the device memory and the stream
//! budget), renders its runs of the flex-block tree's cells in the
//! visibility order as region images (its rays request only bricks its
//! region meets), and the images are composited in that order. A sample's
//! level is a function of its ray and `t` alone, so every node samples
//! exactly where one node would; a frame has converged when every run
//! requested nothing.

use super::{LodOptions, LodRenderer, LodStats};
use crate::bricks::Region;
use crate::composite::{CompositeMethod, CompositeStats, Compositor, Layer};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::nodes::{cells_of, runs_of, Partition};
use crate::renderer::{fill_metadata, Frame, Rendered};
use flexblock_partition::partitioners::FlexBlockTree;
use flexblock_partition::BrickSource;
use flexblock_raytrace::VolumeGeometry;
use std::sync::Arc;
use std::time::Instant;

/// What a level-of-detail frame over nodes did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LodNodeStats {
    /// Every run requested nothing.
    pub converged: bool,
    /// Some node's wanted set did not fit its pool.
    pub lod_budget_limited: bool,
    /// Per node, its last run's figures (none: no run on screen).
    pub nodes: Vec<Option<LodStats>>,
    /// Samples per level, all runs.
    pub levels_sampled: Vec<u64>,
    pub samples: u64,
    pub lod_requests: u64,
    pub lod_bytes_uploaded: u64,
    pub images: usize,
    pub composite: CompositeStats,
    /// Sum of the runs' GPU times and the compositing, ms (one device).
    pub serial_gpu_ms: f64,
    /// Computed: the slowest node plus the compositing's critical path.
    pub parallel_gpu_ms: f64,
    pub frame_ms: f64,
}

/// Renders level-of-detail frames over a flex-block tree's nodes.
#[derive(Debug)]
pub struct LodNodes {
    partition: Partition,
    renderers: Vec<LodRenderer>,
    compositor: Compositor,
    geometry: VolumeGeometry,
    method: CompositeMethod,
    /// Frames rendered (every node's eviction clock).
    frames: u64,
}

impl LodNodes {
    /// One renderer per node of `tree` (nodes 0 to the largest named),
    /// each with an even share of `options`' device memory, host memory
    /// and stream budget.
    pub fn new(
        device: &Device,
        levels: &[Arc<dyn BrickSource>],
        geometry: VolumeGeometry,
        options: LodOptions,
        tree: FlexBlockTree,
        method: CompositeMethod,
    ) -> Result<Self> {
        let dims = levels
            .first()
            .ok_or_else(|| Error::Unsupported("no levels".into()))?
            .layout()
            .dims;
        if tree.bounds != flexblock_partition::Box3::from_dims(dims) {
            return Err(Error::Unsupported(format!(
                "the partition covers {:?} but the volume is {dims:?} voxels: it was made for another store",
                tree.bounds.hi
            )));
        }
        let count = tree.node_count().max(1) as u64;
        let total = options
            .device_memory
            .unwrap_or(device.info().device_local_heap / 2);
        let share = LodOptions {
            device_memory: Some(total / count),
            host_memory: (options.host_memory / count).max(1),
            stream_bytes: (options.stream_bytes / count).max(1),
            ..options
        };
        let renderers = (0..count)
            .map(|n| {
                LodRenderer::new(device, levels.to_vec(), geometry, share).map_err(|e| match e {
                    Error::Unsupported(m) => Error::Unsupported(format!(
                        "render node {n} of {count} (a {:.0} MiB share of the device memory): {m}",
                        total as f64 / count as f64 / 1048576.0
                    )),
                    other => other,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            partition: Partition::Tree(tree),
            renderers,
            compositor: Compositor::new(device)?,
            geometry,
            method,
            frames: 0,
        })
    }

    /// Render nodes.
    pub fn node_count(&self) -> usize {
        self.renderers.len()
    }

    /// Renders `frame`: every node its runs, front to back, then the
    /// composite.
    pub fn render(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
    ) -> Result<(Rendered, LodNodeStats)> {
        let start = Instant::now();
        let runs = runs_of(cells_of(&self.partition, &self.geometry, frame)?);
        let levels = self.renderers[0].levels();
        let mut stats = LodNodeStats {
            converged: true,
            nodes: vec![None; self.renderers.len()],
            levels_sampled: vec![0; levels],
            ..Default::default()
        };
        // One clock and one bias for every node.
        self.frames += 1;
        let bias = self
            .renderers
            .iter()
            .map(LodRenderer::extra_bias)
            .max()
            .unwrap_or(0);
        for r in &mut self.renderers {
            r.set_frame(self.frames);
            r.set_extra_bias(bias);
        }
        let mut node_gpu = vec![0.0f64; self.renderers.len()];
        let mut layers: Vec<Layer> = Vec::with_capacity(runs.len());
        let rendered = (|| -> Result<()> {
            for (node, _, boxes) in runs {
                let region = Region::new(boxes)?;
                let r = self.renderers[node as usize].render_region(device, frame, &region)?;
                let Some((image, rect, s)) = r else { continue };
                stats.converged &= s.converged;
                stats.lod_budget_limited |= s.lod_budget_limited;
                stats.samples += s.samples;
                stats.lod_requests += s.lod_requests;
                stats.lod_bytes_uploaded += s.lod_bytes_uploaded;
                for (a, b) in stats.levels_sampled.iter_mut().zip(&s.levels_sampled) {
                    *a += b;
                }
                node_gpu[node as usize] += s.gpu_ms.unwrap_or(0.0);
                stats.nodes[node as usize] = Some(s);
                layers.push(Layer { image, rect });
            }
            Ok(())
        })();
        if let Err(e) = rendered {
            Layer::release_all(device, layers);
            return Err(e);
        }
        stats.images = layers.len();
        let (image, composite) =
            self.compositor
                .composite(device, layers, (frame.width, frame.height), self.method)?;
        (stats.serial_gpu_ms, stats.parallel_gpu_ms) =
            crate::composite::node_frame_gpu_ms(&node_gpu, &composite);
        stats.composite = composite;
        stats.frame_ms = start.elapsed().as_secs_f64() * 1e3;
        let mut rendered = Rendered {
            image,
            gpu_ms: Some(stats.serial_gpu_ms),
            wall_ms: stats.frame_ms,
            samples: stats.samples,
        };
        let meta = &mut rendered.image.metadata;
        fill_metadata(
            meta,
            device,
            frame,
            stats.samples,
            stats.frame_ms,
            Some(stats.serial_gpu_ms),
        );
        let sampled: Vec<String> = stats.levels_sampled.iter().map(u64::to_string).collect();
        meta.set("lod", "auto")
            .set("levels_sampled", sampled.join(","))
            .set("converged", stats.converged)
            .set("nodes", self.renderers.len())
            .set("node_images", stats.images)
            .set(
                "parallel_gpu_ms_computed",
                format!("{:.3}", stats.parallel_gpu_ms),
            );
        Ok((rendered, stats))
    }

    /// Destroys every node's resources after all submitted work.
    pub fn destroy(self, device: &Device) -> Result<()> {
        device.wait_idle()?;
        for r in self.renderers {
            r.destroy(device)?;
        }
        self.compositor.destroy(device);
        Ok(())
    }
}
