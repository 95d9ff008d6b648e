//! Render nodes (ALGORITHMS.md §13): a flex-block tree's cells, each
//! assigned to a node, rendered by per-node brick renderers — each with its
//! own pool, staging and accumulation image, sized so that all pools
//! together fit the budget — and composited in the tree's visibility order.
//!
//! Per frame the tree gives the front-to-back order of the cells for the
//! eye; consecutive cells of one node form a *run*, and each run becomes
//! one image (the original's inter-node images: a node whose cells are not
//! contiguous in the order sends more than one). A run's samples are those
//! inside its cells' boxes ([`Region`]): along any ray the cells of a
//! contiguous run are met one after another, so the run's image is its
//! cells' front-to-back composite. Tiles cut by a cell face are uploaded
//! by every node they meet (reported as duplicated bytes). On one device
//! the nodes render one after another; the *parallel* frame time — the
//! slowest node plus the compositing critical path — is computed from
//! their measured GPU times, never measured.

use crate::bricks::{BrickOptions, BrickRenderer, FrameStats, Overlap, Region};
use crate::composite::{CompositeMethod, CompositeStats, Compositor, Layer};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::renderer::{fill_metadata, Frame, Rendered};
use flexblock_partition::partitioners::FlexBlockTree;
use flexblock_partition::{Box3, BrickSource};
use flexblock_raytrace::VolumeGeometry;
use std::sync::Arc;
use std::time::Instant;

/// One node's share of a frame.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct NodeStats {
    /// Images it produced (runs on screen).
    pub images: usize,
    /// Its runs' GPU time (timestamps), ms.
    pub gpu_ms: f64,
    /// Host time of its runs, ms.
    pub wall_ms: f64,
    /// Ray-cast passes over its runs.
    pub passes: usize,
    pub uploaded: usize,
    pub bytes_uploaded: u64,
    pub samples: u64,
    /// Cells assigned to it.
    pub cells: usize,
}

/// What a frame over render nodes cost.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct NodeFrameStats {
    pub nodes: Vec<NodeStats>,
    /// Images composited.
    pub images: usize,
    pub composite: CompositeStats,
    /// Sum of every node's GPU time and the compositing (measured, one
    /// device, one node after another), ms.
    pub serial_gpu_ms: f64,
    /// Computed: the slowest node's GPU time plus the compositing critical
    /// path, as if every node had its own device, ms.
    pub parallel_gpu_ms: f64,
    /// Host time of the whole frame, ms.
    pub frame_ms: f64,
    /// Bytes of data tiles that more than one node uploads (each extra
    /// node counted), for the whole volume.
    pub duplicated_bytes: u64,
    /// Every image, in composite order.
    pub runs: Vec<RunStats>,
}

/// One node image (a run of a node's cells) of a frame.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct RunStats {
    pub node: u32,
    /// The run's cells (tree cell indices), front to back.
    pub cells: Vec<u32>,
    /// GPU time of its passes, ms.
    pub gpu_ms: f64,
    /// Pixels of its screen rectangle.
    pub pixels: u64,
}

/// Renders frames of one brick source over a partition's render nodes.
#[derive(Debug)]
pub struct NodeRenderer {
    tree: FlexBlockTree,
    renderers: Vec<BrickRenderer>,
    compositor: Compositor,
    geometry: VolumeGeometry,
    method: CompositeMethod,
    duplicated_bytes: u64,
}

impl NodeRenderer {
    /// Node renderers for `tree`'s cells (cell `c` on node
    /// `tree.cells[c].node`; every node from 0 to the largest has a
    /// renderer, also one without cells). `options.device_memory` and
    /// `options.host_memory` are the totals, split evenly over the nodes.
    pub fn new(
        device: &Device,
        source: Arc<dyn BrickSource>,
        geometry: VolumeGeometry,
        options: BrickOptions,
        tree: FlexBlockTree,
        method: CompositeMethod,
    ) -> Result<Self> {
        let layout = *source.layout();
        if tree.bounds != Box3::from_dims(layout.dims) {
            return Err(Error::Unsupported(format!(
                "the partition covers {:?} but the volume is {:?} voxels: it was made for another store",
                tree.bounds.hi, layout.dims
            )));
        }
        let count = tree
            .cells
            .iter()
            .map(|c| c.node as usize + 1)
            .max()
            .unwrap_or(1);
        let total = options
            .device_memory
            .unwrap_or(device.info().device_local_heap / 2);
        let per_node = BrickOptions {
            device_memory: Some(total / count as u64),
            host_memory: (options.host_memory / count as u64).max(1),
            ..options
        };
        let regions: Vec<Option<Region>> = (0..count as u32)
            .map(|n| {
                let boxes: Vec<Box3> = tree
                    .cells
                    .iter()
                    .filter(|c| c.node == n)
                    .map(|c| c.bounds)
                    .collect();
                Region::new(boxes).ok()
            })
            .collect();
        let mut renderers = Vec::with_capacity(count);
        for (n, region) in regions.iter().enumerate() {
            let r = BrickRenderer::for_region(
                device,
                Arc::clone(&source),
                geometry,
                per_node,
                region.as_ref(),
            )
            .map_err(|e| match e {
                Error::Unsupported(m) => Error::Unsupported(format!(
                    "render node {n} of {count} (a {:.0} MiB share of the device memory): {m}",
                    per_node.device_memory.unwrap_or(0) as f64 / 1048576.0
                )),
                other => other,
            })?;
            renderers.push(r);
        }
        // The same gradients everywhere, or node images would not match.
        let first = renderers[0].gradient();
        if renderers.iter().any(|r| r.gradient() != first) {
            for r in renderers.drain(..) {
                r.destroy(device)?;
            }
            let exact = BrickOptions {
                gradient: crate::bricks::Gradient::Exact,
                ..per_node
            };
            for region in &regions {
                renderers.push(BrickRenderer::for_region(
                    device,
                    Arc::clone(&source),
                    geometry,
                    exact,
                    region.as_ref(),
                )?);
            }
        }
        let record = (layout.record_voxels() * layout.voxel.bytes()) as u64;
        let duplicated_bytes = source
            .ranges()
            .data_tiles()
            .iter()
            .map(|&t| {
                let k = regions
                    .iter()
                    .flatten()
                    .filter(|r| r.overlap(&layout, t) != Overlap::Outside)
                    .count() as u64;
                k.saturating_sub(1) * record
            })
            .sum();
        Ok(Self {
            tree,
            renderers,
            compositor: Compositor::new(device)?,
            geometry,
            method,
            duplicated_bytes,
        })
    }

    /// Render nodes.
    pub fn node_count(&self) -> usize {
        self.renderers.len()
    }

    /// The renderer of node `n` (its pool, its gradient mode).
    pub fn node(&self, n: usize) -> Option<&BrickRenderer> {
        self.renderers.get(n)
    }

    /// How node images are combined from now on.
    pub fn set_method(&mut self, method: CompositeMethod) {
        self.method = method;
    }

    /// The cells' front-to-back order for `frame`'s camera.
    pub fn order(&self, frame: &Frame<'_>) -> Result<Vec<u32>> {
        let rays = frame.camera.rays(frame.width, frame.height)?;
        let g = &self.geometry;
        // Tree units: voxel i spans [i, i + 1), its centre at i + 1/2.
        let to_tree = |a: usize, w: f32| f64::from((w - g.origin[a]) / g.spacing[a] + 0.5);
        Ok(if rays.perspective {
            let e = [0, 1, 2].map(|a| to_tree(a, rays.eye[a]));
            self.tree.order_perspective(e)
        } else {
            // Spacing is positive: the direction's signs are the same.
            let d = [0, 1, 2].map(|a| f64::from(rays.forward[a]));
            self.tree.order_orthographic(d)
        })
    }

    /// The partition.
    pub fn tree(&self) -> &FlexBlockTree {
        &self.tree
    }

    /// Renders `frame`: every node its runs, then the composite.
    pub fn render(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
    ) -> Result<(Rendered, NodeFrameStats)> {
        let start = Instant::now();
        let order = self.order(frame)?;
        let mut runs: Vec<(u32, Vec<u32>)> = Vec::new();
        for &c in &order {
            let node = self.tree.cells[c as usize].node;
            match runs.last_mut() {
                Some((n, cells)) if *n == node => cells.push(c),
                _ => runs.push((node, vec![c])),
            }
        }
        let mut stats = NodeFrameStats {
            nodes: vec![NodeStats::default(); self.renderers.len()],
            duplicated_bytes: self.duplicated_bytes,
            ..Default::default()
        };
        for c in &self.tree.cells {
            stats.nodes[c.node as usize].cells += 1;
        }
        let mut layers: Vec<Layer> = Vec::with_capacity(runs.len());
        let mut samples = 0u64;
        let rendered = (|| -> Result<()> {
            for (node, cells) in runs {
                let boxes = cells
                    .iter()
                    .map(|&c| self.tree.cells[c as usize].bounds)
                    .collect();
                let region = Region::new(boxes)?;
                let t = Instant::now();
                let r = self.renderers[node as usize].render_region(device, frame, &region)?;
                let s = &mut stats.nodes[node as usize];
                s.wall_ms += t.elapsed().as_secs_f64() * 1e3;
                let Some(img) = r else { continue };
                add(s, &img.stats);
                samples += img.stats.samples;
                stats.runs.push(RunStats {
                    node,
                    cells,
                    gpu_ms: img.stats.gpu_ms.unwrap_or(0.0),
                    pixels: u64::from(img.rect[2] - img.rect[0])
                        * u64::from(img.rect[3] - img.rect[1]),
                });
                layers.push(Layer {
                    image: img.image,
                    rect: img.rect,
                });
            }
            Ok(())
        })();
        if let Err(e) = rendered {
            let last = device.last_submission();
            for l in layers {
                device.release_image_after(l.image, last);
            }
            return Err(e);
        }
        stats.images = layers.len();
        let (image, composite) =
            self.compositor
                .composite(device, layers, (frame.width, frame.height), self.method)?;
        stats.composite = composite;
        let node_gpu: Vec<f64> = stats.nodes.iter().map(|n| n.gpu_ms).collect();
        let comp = stats.composite.gpu_ms.unwrap_or(0.0);
        stats.serial_gpu_ms = node_gpu.iter().sum::<f64>() + comp;
        stats.parallel_gpu_ms = node_gpu.iter().copied().fold(0.0, f64::max)
            + stats.composite.critical_ms.unwrap_or(0.0);
        stats.frame_ms = start.elapsed().as_secs_f64() * 1e3;
        let mut rendered = Rendered {
            image,
            gpu_ms: Some(stats.serial_gpu_ms),
            wall_ms: stats.frame_ms,
            samples,
        };
        fill_metadata(
            &mut rendered.image.metadata,
            device,
            frame,
            samples,
            stats.frame_ms,
            Some(stats.serial_gpu_ms),
        );
        rendered
            .image
            .metadata
            .set("nodes", self.renderers.len())
            .set("partition", self.tree.made_by.clone())
            .set("node_images", stats.images)
            .set("composite", format!("{:?}", self.method).to_lowercase())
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

fn add(n: &mut NodeStats, s: &FrameStats) {
    n.images += 1;
    n.gpu_ms += s.gpu_ms.unwrap_or(0.0);
    n.passes += s.passes;
    n.uploaded += s.uploaded;
    n.bytes_uploaded += s.bytes_uploaded;
    n.samples += s.samples;
}
