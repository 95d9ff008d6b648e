//! Render nodes (docs/algorithms.md §13): a flex-block tree's cells, each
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
//! their measured GPU times, never measured. When the budget split over
//! the nodes leaves each fewer than a few slots, the nodes take turns on
//! one pool of the whole budget instead (said in the stats).
//!
//! Across processes each rank is one node ([`NodeRenderer::for_node`]):
//! it renders only its own runs ([`NodeRenderer::render_own`]) on its own
//! device and reads their images back for the exchange between ranks; the
//! runs and their order are the same on every rank.

use crate::bricks::{BrickOptions, BrickRenderer, FrameStats, Overlap, Region};
use crate::composite::{CompositeMethod, Compositor, Layer};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::renderer::{fill_metadata, Frame, Rendered};
use flexblock_partition::partitioners::{FlexBlockTree, GroupedPartition};
use flexblock_partition::{Box3, BrickSource};
use flexblock_raytrace::VolumeGeometry;
use std::sync::Arc;
use std::time::Instant;

mod stats;
pub mod tint;
pub use stats::{NodeFrameStats, NodeStats, RunStats};

/// Fewest slots a node's own pool may have; below, nodes take turns.
const MIN_SLOTS: u32 = 4;

/// What the nodes render.
#[derive(Clone, Debug, PartialEq)]
pub enum Partition {
    /// A flex-block tree: cells with their nodes, ordered for any eye.
    Tree(FlexBlockTree),
    /// Brick grouping: per view octant, cells of coarse bricks of `side`
    /// voxels in front-to-back order, cell `k` on node `k`; orthographic
    /// views only. Samples outside every coarse brick with data are not
    /// rendered (exact when the TF is transparent there: see the note on
    /// the cells' faces in docs/algorithms.md §13).
    Grouping {
        grouping: GroupedPartition,
        side: u32,
    },
}

impl From<FlexBlockTree> for Partition {
    fn from(t: FlexBlockTree) -> Self {
        Partition::Tree(t)
    }
}

/// One node image on the host: run `run` of the frame's order, premultiplied
/// RGBA over frame pixels `rect`, row by row.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunImage {
    pub run: usize,
    pub rect: [u32; 4],
    pub pixels: Vec<[f32; 4]>,
}

/// What one node of a frame rendered ([`NodeRenderer::render_own`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OwnImages {
    /// The node of every run of the frame, front to back.
    pub owners: Vec<u32>,
    /// This node's images, in run order.
    pub images: Vec<RunImage>,
    /// This node's work (`images` counts its images).
    pub stats: NodeStats,
    /// Its runs that showed something.
    pub runs: Vec<RunStats>,
    /// Host time to read the images back, ms.
    pub read_back_ms: f64,
}

/// Renders frames of one brick source over a partition's render nodes.
#[derive(Debug)]
pub struct NodeRenderer {
    partition: Partition,
    /// The octant of the last grouping frame and each coarse brick's node.
    last_octant: Option<(usize, Vec<u32>)>,
    /// One per node, or one that every node takes turns on, or only the
    /// node `only`'s.
    renderers: Vec<BrickRenderer>,
    only: Option<u32>,
    count: usize,
    turns: bool,
    compositor: Compositor,
    geometry: VolumeGeometry,
    method: CompositeMethod,
    duplicated_bytes: u64,
    /// Each node draws in its own colour (`--node-colours`).
    node_colours: bool,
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
        partition: impl Into<Partition>,
        method: CompositeMethod,
    ) -> Result<Self> {
        Self::build(
            device,
            source,
            geometry,
            options,
            partition.into(),
            method,
            None,
        )
    }

    /// Only node `node`'s renderer, for a process that is that one node
    /// (an MPI rank): it renders its runs with [`Self::render_own`];
    /// `options.device_memory` is this device's budget, all of it for the
    /// node.
    pub fn for_node(
        device: &Device,
        source: Arc<dyn BrickSource>,
        geometry: VolumeGeometry,
        options: BrickOptions,
        partition: impl Into<Partition>,
        node: u32,
    ) -> Result<Self> {
        Self::build(
            device,
            source,
            geometry,
            options,
            partition.into(),
            CompositeMethod::Chain,
            Some(node),
        )
    }

    fn build(
        device: &Device,
        source: Arc<dyn BrickSource>,
        geometry: VolumeGeometry,
        options: BrickOptions,
        partition: Partition,
        method: CompositeMethod,
        only: Option<u32>,
    ) -> Result<Self> {
        let layout = *source.layout();
        let count = node_count(&partition, &layout)?;
        if let Some(k) = only.filter(|&k| k as usize >= count) {
            return Err(Error::Unsupported(format!(
                "render node {k} does not exist: the partition has {count} nodes"
            )));
        }
        let total = options
            .device_memory
            .unwrap_or(device.info().device_local_heap / 2);
        // A node alone on its device has all of it.
        let share = if only.is_some() { 1 } else { count as u64 };
        let per_node = BrickOptions {
            device_memory: Some(total / share),
            host_memory: (options.host_memory / share).max(1),
            ..options
        };
        // Shares below a few slots: the nodes take turns on one pool of
        // the whole budget (one renderer renders every node's runs).
        let format = crate::conv::brick_format(layout.voxel);
        let floor = crate::bricks::BrickPool::budget_for(device, &layout, format, MIN_SLOTS)?;
        let turns = total / share < floor && share > 1;
        // A node's region: its tree cells; a grouping's change per octant.
        let regions: Vec<Option<Region>> = (0..count as u32)
            .map(|n| match &partition {
                Partition::Tree(tree) => Region::new(
                    tree.cells
                        .iter()
                        .filter(|c| c.node == n && !c.bounds.is_empty())
                        .map(|c| c.bounds)
                        .collect(),
                )
                .ok(),
                Partition::Grouping { .. } => None,
            })
            .collect();
        let (per_node, own): (BrickOptions, Vec<Option<&Region>>) = if turns {
            (
                BrickOptions {
                    device_memory: Some(total),
                    ..options
                },
                vec![None],
            )
        } else if let Some(k) = only {
            (per_node, vec![regions[k as usize].as_ref()])
        } else {
            (per_node, regions.iter().map(Option::as_ref).collect())
        };
        let mut renderers = Vec::with_capacity(own.len());
        for (n, region) in own.iter().enumerate() {
            let r =
                BrickRenderer::for_region(device, Arc::clone(&source), geometry, per_node, *region)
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
            for region in &own {
                renderers.push(BrickRenderer::for_region(
                    device,
                    Arc::clone(&source),
                    geometry,
                    exact,
                    *region,
                )?);
            }
        }
        let duplicated_bytes = duplicated_bytes(source.as_ref(), &regions);
        Ok(Self {
            partition,
            last_octant: None,
            renderers,
            only,
            count,
            turns,
            compositor: Compositor::new(device)?,
            geometry,
            method,
            duplicated_bytes,
            node_colours: false,
        })
    }

    /// Render nodes.
    pub fn node_count(&self) -> usize {
        self.count
    }

    /// True when the nodes' shares of the device memory were too small
    /// and they take turns on one pool of the whole budget.
    pub fn takes_turns(&self) -> bool {
        self.turns
    }

    /// The renderer of node `n` (its pool, its gradient mode).
    pub fn node(&self, n: usize) -> Option<&BrickRenderer> {
        match self.only {
            Some(k) => (k as usize == n).then(|| &self.renderers[0]),
            None => self.renderers.get(if self.turns { 0 } else { n }),
        }
    }

    /// The one node this renderer renders (from [`Self::for_node`]).
    pub fn only(&self) -> Option<u32> {
        self.only
    }

    /// How node images are combined from now on.
    pub fn set_method(&mut self, method: CompositeMethod) {
        self.method = method;
    }

    /// The cells of `frame`, front to back: node, box, cell index (a
    /// grouping cell has one box per coarse brick).
    pub fn cells(&self, frame: &Frame<'_>) -> Result<Vec<(u32, Box3, u32)>> {
        cells_of(&self.partition, &self.geometry, frame)
    }

    /// The partition.
    pub fn partition(&self) -> &Partition {
        &self.partition
    }

    /// A grouping frame: the octant, and the bytes of data tiles whose
    /// node changed since the previous frame (an orbit crossing octants
    /// re-assigns data).
    fn reassigned(&mut self, frame: &Frame<'_>, record: u64) -> Result<u64> {
        let Partition::Grouping { grouping, .. } = &self.partition else {
            return Ok(0);
        };
        let rays = frame.camera.rays(frame.width, frame.height)?;
        let octant = (0..3)
            .filter(|&a| rays.forward[a] > 0.0)
            .map(|a| 1usize << a)
            .sum::<usize>();
        let mut owner = vec![u32::MAX; grouping.tiles.len()];
        for (k, &mask) in grouping.octants[octant].iter().enumerate() {
            for (c, o) in owner.iter_mut().enumerate() {
                if mask >> c & 1 == 1 {
                    *o = k as u32;
                }
            }
        }
        let moved = match &self.last_octant {
            Some((o, prev)) if *o != octant => prev
                .iter()
                .zip(&owner)
                .enumerate()
                .filter(|(_, (a, b))| a != b)
                .map(|(c, _)| grouping.members[c].len() as u64 * record)
                .sum(),
            _ => 0,
        };
        self.last_octant = Some((octant, owner));
        Ok(moved)
    }

    /// The runs of `frame`, front to back: consecutive cells of one node
    /// (node, cell indices, boxes); each run is one node image.
    #[allow(clippy::type_complexity)]
    pub fn runs(&self, frame: &Frame<'_>) -> Result<Vec<(u32, Vec<u32>, Vec<Box3>)>> {
        Ok(runs_of(self.cells(frame)?))
    }

    /// Each node draws its cells in its own colour ([`tint`]), opacity
    /// unchanged: a picture of the partition.
    pub fn set_node_colours(&mut self, on: bool) {
        self.node_colours = on;
    }

    /// Renders `frame`: every node its runs, then the composite.
    pub fn render(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
    ) -> Result<(Rendered, NodeFrameStats)> {
        if let Some(k) = self.only {
            return Err(Error::Unsupported(format!(
                "this renderer is render node {k} alone: it renders its own runs (render_own)"
            )));
        }
        let start = Instant::now();
        let counted = device.counters();
        let cells = self.cells(frame)?;
        let runs = self.runs(frame)?;
        let layout = *self.renderers[0].layout();
        let record = (layout.record_voxels() * layout.voxel.bytes()) as u64;
        let reassigned_bytes = self.reassigned(frame, record)?;
        let mut stats = NodeFrameStats {
            nodes: vec![NodeStats::default(); self.count],
            turns: self.turns,
            duplicated_bytes: self.duplicated_bytes,
            ..Default::default()
        };
        stats.reassigned_bytes = reassigned_bytes;
        let mut seen = std::collections::HashSet::new();
        for &(node, _, c) in &cells {
            if seen.insert(c) {
                stats.nodes[node as usize].cells += 1;
            }
        }
        let mut layers: Vec<Layer> = Vec::with_capacity(runs.len());
        let mut samples = 0u64;
        let rendered = (|| -> Result<()> {
            for (node, cells, boxes) in runs {
                let region = Region::new(boxes)?;
                let t = Instant::now();
                let which = if self.turns { 0 } else { node as usize };
                let tinted = self.node_colours.then(|| tint::tinted(frame.tf, node));
                let own = Frame {
                    tf: tinted.as_ref().unwrap_or(frame.tf),
                    ..frame.clone()
                };
                let r = self.renderers[which].render_region(device, &own, &region)?;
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
                    samples: img.stats.samples,
                    lookups: img.stats.lookups,
                });
                layers.push(Layer {
                    image: img.image,
                    rect: img.rect,
                });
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
        stats.composite = composite;
        let node_gpu: Vec<f64> = stats.nodes.iter().map(|n| n.gpu_ms).collect();
        (stats.serial_gpu_ms, stats.parallel_gpu_ms) =
            crate::composite::node_frame_gpu_ms(&node_gpu, &stats.composite);
        stats.frame_ms = start.elapsed().as_secs_f64() * 1e3;
        stats.host = device.counters().since(&counted);
        let mut rendered = self.frame_image(
            device,
            frame,
            image,
            samples,
            (stats.frame_ms, stats.serial_gpu_ms),
            stats.images,
        );
        rendered.image.metadata.set(
            "parallel_gpu_ms_computed",
            format!("{:.3}", stats.parallel_gpu_ms),
        );
        Ok((rendered, stats))
    }

    /// This node's share of `frame` (a renderer from [`Self::for_node`]):
    /// the frame's runs in order, and the images of this node's runs read
    /// back to the host. A run that shows nothing has no image.
    pub fn render_own(&mut self, device: &Device, frame: &Frame<'_>) -> Result<OwnImages> {
        let Some(me) = self.only else {
            return Err(Error::Unsupported(
                "render_own needs a renderer of one node (NodeRenderer::for_node)".into(),
            ));
        };
        let runs = self.runs(frame)?;
        let mut out = OwnImages {
            owners: runs.iter().map(|r| r.0).collect(),
            ..Default::default()
        };
        let mut seen = std::collections::HashSet::new();
        for (node, cells, _) in &runs {
            if *node == me {
                out.stats.cells += cells.iter().filter(|&&c| seen.insert(c)).count();
            }
        }
        let mut layers = Vec::new();
        let mut which = Vec::new();
        let rendered = (|| -> Result<()> {
            for (i, (node, cells, boxes)) in runs.into_iter().enumerate() {
                if node != me {
                    continue;
                }
                let t = Instant::now();
                let r = self.renderers[0].render_region(device, frame, &Region::new(boxes)?)?;
                out.stats.wall_ms += t.elapsed().as_secs_f64() * 1e3;
                let Some(img) = r else { continue };
                add(&mut out.stats, &img.stats);
                out.runs.push(RunStats {
                    node,
                    cells,
                    gpu_ms: img.stats.gpu_ms.unwrap_or(0.0),
                    pixels: u64::from(img.rect[2] - img.rect[0])
                        * u64::from(img.rect[3] - img.rect[1]),
                    samples: img.stats.samples,
                    lookups: img.stats.lookups,
                });
                which.push(i);
                layers.push(Layer {
                    image: img.image,
                    rect: img.rect,
                });
            }
            Ok(())
        })();
        if let Err(e) = rendered {
            Layer::release_all(device, layers);
            return Err(e);
        }
        let t = Instant::now();
        let images = self.compositor.read_back(device, layers)?;
        out.read_back_ms = t.elapsed().as_secs_f64() * 1e3;
        out.images = which
            .into_iter()
            .zip(images)
            .map(|(run, (rect, pixels))| RunImage { run, rect, pixels })
            .collect();
        Ok(out)
    }

    /// A composited frame with the metadata every node frame carries:
    /// `(wall, GPU)` ms, the node images composited.
    pub fn frame_image(
        &self,
        device: &Device,
        frame: &Frame<'_>,
        image: flexblock_raytrace::Image,
        samples: u64,
        (wall_ms, gpu_ms): (f64, f64),
        images: usize,
    ) -> Rendered {
        let mut rendered = Rendered {
            image,
            gpu_ms: Some(gpu_ms),
            wall_ms,
            samples,
        };
        fill_metadata(
            &mut rendered.image.metadata,
            device,
            frame,
            samples,
            wall_ms,
            Some(gpu_ms),
        );
        rendered
            .image
            .metadata
            .set("nodes", self.count)
            .set("nodes_take_turns", self.turns)
            .set(
                "partition",
                match &self.partition {
                    Partition::Tree(t) => t.made_by.clone(),
                    Partition::Grouping { grouping, .. } => {
                        format!("brick grouping, coarsening {}", grouping.factor)
                    }
                },
            )
            .set("node_images", images)
            .set("composite", format!("{:?}", self.method).to_lowercase());
        rendered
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

/// The cells of `partition` for `frame`, front to back: node, box, cell
/// index (a grouping cell has one box per coarse brick); `geometry`
/// places the partition's voxels.
pub(crate) fn cells_of(
    partition: &Partition,
    geometry: &VolumeGeometry,
    frame: &Frame<'_>,
) -> Result<Vec<(u32, Box3, u32)>> {
    let rays = frame.camera.rays(frame.width, frame.height)?;
    let g = geometry;
    // Spacing is positive: a world direction's signs are the voxels'.
    let d = [0, 1, 2].map(|a| f64::from(rays.forward[a]));
    match partition {
        Partition::Tree(tree) => {
            // Tree units: voxel i spans [i, i + 1), its centre at i + 1/2.
            let to_tree = |a: usize, w: f32| f64::from((w - g.origin[a]) / g.spacing[a] + 0.5);
            let order = if rays.perspective {
                tree.order_perspective([0, 1, 2].map(|a| to_tree(a, rays.eye[a])))
            } else {
                tree.order_orthographic(d)
            };
            // A cell coarsened to nothing (a pyramid level) holds no sample.
            Ok(order
                .into_iter()
                .filter(|&c| !tree.cells[c as usize].bounds.is_empty())
                .map(|c| {
                    (
                        tree.cells[c as usize].node,
                        tree.cells[c as usize].bounds,
                        c,
                    )
                })
                .collect())
        }
        Partition::Grouping { grouping, side } => {
            if rays.perspective {
                return Err(Error::Unsupported(
                    grouping
                        .perspective()
                        .err()
                        .map_or_else(String::new, |e| e.to_string()),
                ));
            }
            let mut out = Vec::new();
            for (k, &mask) in grouping.cells_for(d).iter().enumerate() {
                for (c, t) in grouping.tiles.iter().enumerate() {
                    if mask >> c & 1 == 1 {
                        let lo = t.map(|v| v * side);
                        let hi: [u32; 3] =
                            std::array::from_fn(|a| ((t[a] + 1) * side).min(g.dims[a]));
                        out.push((k as u32, Box3::new(lo, hi), k as u32));
                    }
                }
            }
            Ok(out)
        }
    }
}

/// The runs of `partition` for `frame` (front to back): node, cell
/// indices, boxes — each one node image, as [`NodeRenderer`] renders them.
#[allow(clippy::type_complexity)]
pub fn frame_runs(
    partition: &Partition,
    geometry: &VolumeGeometry,
    frame: &Frame<'_>,
) -> Result<Vec<(u32, Vec<u32>, Vec<Box3>)>> {
    Ok(runs_of(cells_of(partition, geometry, frame)?))
}

/// Consecutive cells of one node in `cells` (front to back) as runs: node,
/// cell indices, boxes; each run is one node image.
#[allow(clippy::type_complexity)]
pub(crate) fn runs_of(cells: Vec<(u32, Box3, u32)>) -> Vec<(u32, Vec<u32>, Vec<Box3>)> {
    let mut runs: Vec<(u32, Vec<u32>, Vec<Box3>)> = Vec::new();
    for (node, b, c) in cells {
        match runs.last_mut() {
            Some((n, cs, boxes)) if *n == node => {
                if cs.last() != Some(&c) {
                    cs.push(c);
                }
                boxes.push(b);
            }
            _ => runs.push((node, vec![c], vec![b])),
        }
    }
    runs
}

fn add(n: &mut NodeStats, s: &FrameStats) {
    n.images += 1;
    n.gpu_ms += s.gpu_ms.unwrap_or(0.0);
    n.passes += s.passes;
    n.uploaded += s.uploaded;
    n.bytes_uploaded += s.bytes_uploaded;
    n.samples += s.samples;
}

/// The number of render nodes `partition` names, checked against the
/// volume's `layout` (a tree made for these dimensions, a grouping of
/// whole tiles).
fn node_count(partition: &Partition, layout: &flexblock_partition::BrickLayout) -> Result<usize> {
    Ok(match partition {
        Partition::Tree(tree) => {
            if tree.bounds != Box3::from_dims(layout.dims) {
                return Err(Error::Unsupported(format!(
                    "the partition covers {:?} but the volume is {:?} voxels: it was made for another store",
                    tree.bounds.hi, layout.dims
                )));
            }
            tree.node_count().max(1)
        }
        Partition::Grouping { grouping, side } => {
            if *side == 0 || side % layout.tile != 0 {
                return Err(Error::Unsupported(format!(
                    "coarse bricks of {side} voxels are not whole tiles of {}",
                    layout.tile
                )));
            }
            grouping
                .octants
                .iter()
                .map(Vec::len)
                .max()
                .unwrap_or(1)
                .max(1)
        }
    })
}

/// Bytes of bricks that more than one of `regions` meets: uploaded once
/// per node that meets them.
fn duplicated_bytes(source: &dyn BrickSource, regions: &[Option<Region>]) -> u64 {
    let layout = source.layout();
    let record = (layout.record_voxels() * layout.voxel.bytes()) as u64;
    source
        .ranges()
        .data_tiles()
        .iter()
        .map(|&t| {
            let k = regions
                .iter()
                .flatten()
                .filter(|r| r.overlap(layout, t) != Overlap::Outside)
                .count() as u64;
            k.saturating_sub(1) * record
        })
        .sum()
}
