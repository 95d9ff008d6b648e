//! A scene built for tracing: volumes loaded and placed, primitives with
//! their materials, lights, the box the cells tile, the sample step and the
//! effect set. [`SceneFile`] is the plain record; [`World`] is what the
//! tracers read.

use crate::integrator::Reference;
use crate::scene::{Effects, LightSpec, MaterialSpec, ObjectSpec, SceneFile, VolumeSpec};
use crate::surfaces::{self, Hit};
use crate::tracer::skip::EmptyBlocks;
use crate::{Aabb, Camera, Error, Phong, Projection, Ray, RaycastSettings, Result};
use crate::{TransferFunction, VolumeGeometry};
use flexblock_partition::formats::open_source_with;
use flexblock_partition::store::{Store, StoreBricks};
use flexblock_partition::{
    procedural, BrickSource, RawLayout, Volume, VolumeBricks, VoxelData, VoxelType,
};
use glam::{Quat, Vec3};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// Most volumes in one scene (ray state keeps one iso-surface sample each).
pub const MAX_VOLUMES: usize = 4;

/// A volume ready to sample, with its look.
#[derive(Debug)]
pub struct SceneVolume {
    pub name: String,
    pub data: Reference,
    pub tf: TransferFunction,
    /// Step, reference step and shading of its samples (the global step).
    pub settings: RaycastSettings,
    /// The same without shading, for shadow rays (they only attenuate).
    pub unshaded: RaycastSettings,
    /// Declared iso-surface value and its material.
    pub iso: Option<(f32, usize)>,
    /// Shadow rays from this volume's samples (opt-in, and only when a light
    /// casts shadows).
    pub volume_shadows: bool,
    /// Its empty blocks, for empty-space skipping.
    pub blocks: EmptyBlocks,
    pub bounds: Aabb,
    /// The store directory the volume was read from, if it came from one.
    pub store: Option<PathBuf>,
    bricks: OnceLock<Arc<dyn BrickSource>>,
}

/// Tile side of the bricks a volume that is not a store is cut into for
/// [`SceneVolume::bricks`].
pub const VALUE_TILE: u32 = 32;

impl SceneVolume {
    /// The volume as bricks, for tracers that fetch cells rather than hold
    /// the volume (the GPU tracer): a store's own bricks, read from disk as
    /// they are asked for; any other volume's values cut on the fly into
    /// tiles of [`VALUE_TILE`] (a copy of them). Built on first use.
    pub fn bricks(&self) -> Result<Arc<dyn BrickSource>> {
        if let Some(b) = self.bricks.get() {
            return Ok(Arc::clone(b));
        }
        let made: Arc<dyn BrickSource> = match &self.store {
            Some(dir) => Arc::new(StoreBricks::open(dir)?),
            None => {
                let g = self.data.geometry();
                let values = VoxelData::F32(self.data.values().to_vec());
                let vol = Volume::new(g.dims, g.spacing.to_array(), values)?;
                Arc::new(VolumeBricks::from_volume(
                    vol,
                    VALUE_TILE,
                    self.name.clone(),
                )?)
            }
        };
        Ok(Arc::clone(self.bricks.get_or_init(|| made)))
    }
}

/// A geometric primitive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    Plane {
        point: Vec3,
        normal: Vec3,
    },
    Rectangle {
        corner: Vec3,
        u: Vec3,
        v: Vec3,
        two_sided: bool,
    },
    Sphere {
        center: Vec3,
        radius: f32,
    },
    Box {
        min: Vec3,
        max: Vec3,
    },
}

impl Shape {
    /// Closed shapes have an inside (a refracted ray changes medium).
    pub fn is_closed(&self) -> bool {
        matches!(self, Shape::Sphere { .. } | Shape::Box { .. })
    }

    /// Whether `p` lies inside a closed shape (never for open ones).
    pub fn contains(&self, p: Vec3) -> bool {
        match *self {
            Shape::Sphere { center, radius } => (p - center).length_squared() < radius * radius,
            Shape::Box { min, max } => p.cmpgt(min).all() && p.cmplt(max).all(),
            _ => false,
        }
    }

    fn hit(&self, ray: &Ray) -> Option<Hit> {
        match *self {
            Shape::Plane { point, normal } => surfaces::plane(ray, point, normal, 0.0),
            Shape::Rectangle {
                corner,
                u,
                v,
                two_sided,
            } => {
                if !two_sided && u.cross(v).dot(ray.dir) >= 0.0 {
                    return None; // from behind (or edge-on): not there
                }
                surfaces::rectangle(ray, corner, u, v, 0.0)
            }
            Shape::Sphere { center, radius } => surfaces::sphere(ray, center, radius, 0.0),
            Shape::Box { min, max } => surfaces::aabb(ray, min, max, 0.0),
        }
    }
}

/// A primitive and its material index.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Object {
    pub shape: Shape,
    pub material: usize,
}

/// A light, with the direction towards it and its distance from a point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    pub spec: LightSpec,
}

impl Light {
    /// Unit direction from `p` towards the light and the distance to it
    /// (infinite for directional lights).
    pub fn towards(&self, p: Vec3) -> (Vec3, f32) {
        match self.spec {
            LightSpec::Point { position, .. } => {
                let d = Vec3::from(position) - p;
                let len = d.length();
                (d / len, len)
            }
            LightSpec::Directional { direction, .. } => {
                (-Vec3::from(direction).normalize(), f32::INFINITY)
            }
        }
    }

    pub fn color(&self) -> Vec3 {
        match self.spec {
            LightSpec::Point { color, .. } | LightSpec::Directional { color, .. } => color.into(),
        }
    }

    pub fn casts_shadows(&self) -> bool {
        match self.spec {
            LightSpec::Point { cast_shadows, .. } | LightSpec::Directional { cast_shadows, .. } => {
                cast_shadows
            }
        }
    }
}

/// The nearest geometry hit of a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectHit {
    pub hit: Hit,
    pub object: u32,
}

/// A scene ready to trace.
#[derive(Debug)]
pub struct World {
    pub scene: SceneFile,
    pub volumes: Vec<SceneVolume>,
    pub objects: Vec<Object>,
    pub lights: Vec<Light>,
    /// The box the cells tile: the union of the volumes' boxes (a unit box
    /// at the origin when there is no volume).
    pub bounds: Aabb,
    /// Sample step `Δs`, world units; samples lie at `k·Δs` on every ray.
    pub step: f32,
    /// Size of the scene, for the surface offset rule.
    pub extent: f32,
    pub effects: Effects,
    /// Skip empty space when marching (on by default; the images are the
    /// same either way).
    pub skip_empty: bool,
    /// Rays pass through cells where they would take only empty samples,
    /// without queuing there (on by default; the same images, fewer
    /// fetches — see `tracer::skip::pass_empty`).
    pub pass_empty_cells: bool,
}

/// How a world is built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WorldOptions {
    /// Host memory for volumes, in bytes (`trace --memory`): a volume whose
    /// values (`f32`) fit is held whole; a store larger than that is read
    /// through a brick cache of half of it; any other volume file larger
    /// than that is refused (prep it into a store).
    pub memory: u64,
}

impl Default for WorldOptions {
    fn default() -> Self {
        Self { memory: 2 << 30 }
    }
}

impl World {
    /// Builds `scene`, reading volume files relative to `base`, with the
    /// default options.
    pub fn build(scene: &SceneFile, base: &Path) -> Result<Self> {
        Self::build_with(scene, base, WorldOptions::default())
    }

    /// Builds `scene`, reading volume files relative to `base`.
    pub fn build_with(scene: &SceneFile, base: &Path, options: WorldOptions) -> Result<Self> {
        if scene.volumes.len() > MAX_VOLUMES {
            return Err(Error::invalid(
                "volumes",
                format!("at most {MAX_VOLUMES} volumes, got {}", scene.volumes.len()),
            ));
        }
        let mut loaded = Vec::new();
        for (i, v) in scene.volumes.iter().enumerate() {
            loaded.push(load_volume(v, base, options.memory).map_err(|e| {
                Error::invalid("volumes", format!("volume {i} (`{}`): {e}", v.source))
            })?);
        }
        let min_voxel = loaded
            .iter()
            .map(|(vol, spec)| {
                spec.voxel_size * vol.spacing().iter().copied().fold(f32::MAX, f32::min)
            })
            .fold(f32::MAX, f32::min);
        let step = match scene.image.step {
            Some(s) if s.is_finite() && s > 0.0 => s,
            Some(s) => {
                return Err(Error::invalid(
                    "image.step",
                    format!("must be > 0, got {s}"),
                ))
            }
            None if loaded.is_empty() => 1.0,
            None => 0.5 * min_voxel,
        };
        let mut volumes = Vec::new();
        let effects = scene.effects();
        for (i, (vol, spec)) in loaded.into_iter().enumerate() {
            let mut v = place_volume(i, vol, spec, step, base)?;
            v.volume_shadows &= effects.volume_shadows;
            volumes.push(v);
        }
        let bounds = volumes
            .iter()
            .map(|v| v.bounds)
            .reduce(|a, b| a.union(&b))
            .unwrap_or(Aabb {
                lo: Vec3::splat(-0.5),
                hi: Vec3::splat(0.5),
            });
        let objects: Vec<Object> = scene
            .objects
            .iter()
            .map(build_object)
            .collect::<Result<_>>()?;
        let mut extent = (bounds.hi - bounds.lo).abs().max_element();
        for o in &objects {
            extent = extent.max(match o.shape {
                Shape::Plane { point, .. } => point.abs().max_element(),
                Shape::Rectangle { corner, u, v, .. } => {
                    (corner.abs() + u.abs() + v.abs()).max_element()
                }
                Shape::Sphere { center, radius } => center.abs().max_element() + radius,
                Shape::Box { min, max } => min.abs().max(max.abs()).max_element(),
            });
        }
        for (i, l) in scene.lights.iter().enumerate() {
            let (v, what) = match l {
                LightSpec::Point { position, .. } => (Vec3::from(*position), "position"),
                LightSpec::Directional { direction, .. } => (Vec3::from(*direction), "direction"),
            };
            let bad = !v.is_finite() || (what == "direction" && v.length() == 0.0);
            if bad {
                return Err(Error::invalid(
                    "lights",
                    format!("light {i}: {what} must be finite (and a direction non-zero)"),
                ));
            }
        }
        Ok(Self {
            scene: scene.clone(),
            volumes,
            objects,
            lights: scene.lights.iter().map(|&spec| Light { spec }).collect(),
            bounds,
            step,
            extent: extent.max(f32::MIN_POSITIVE),
            effects,
            skip_empty: true,
            pass_empty_cells: true,
        })
    }

    /// Loads and builds a scene file.
    pub fn load(path: &Path) -> Result<Self> {
        Self::load_with(path, WorldOptions::default())
    }

    /// Loads and builds a scene file with `options`.
    pub fn load_with(path: &Path, options: WorldOptions) -> Result<Self> {
        let scene = SceneFile::load(path)?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::build_with(&scene, base, options).map_err(|e| Error::file(path, e))
    }

    /// The brick caches of the volumes read through bricks: their reads
    /// so far, per volume (`None` for a volume held whole).
    pub fn brick_stats(&self) -> Vec<Option<crate::bricked::CacheStats>> {
        self.volumes
            .iter()
            .map(|v| v.data.bricks().map(|c| c.stats()))
            .collect()
    }

    /// The first brick read that failed since the last call (a frame
    /// whose samples met one must not be taken as good).
    pub fn take_read_error(&self) -> Result<()> {
        for v in &self.volumes {
            if let Some(e) = v.data.bricks().and_then(|c| c.take_error()) {
                return Err(Error::invalid("volumes", format!("{}: {e}", v.name)));
            }
        }
        Ok(())
    }

    /// The camera of frame `frame`: the scene's eye turned about the
    /// target's vertical axis (the camera's `up`) by `frame · deg_per_frame`.
    pub fn camera(&self, frame: u32, deg_per_frame: f32) -> Camera {
        let c = &self.scene.camera;
        let (eye, target, up) = (Vec3::from(c.eye), Vec3::from(c.target), Vec3::from(c.up));
        let q = Quat::from_axis_angle(
            up.normalize_or_zero(),
            (frame as f32 * deg_per_frame).to_radians(),
        );
        Camera {
            eye: target + q * (eye - target),
            target,
            up,
            projection: Projection::Perspective {
                fovy_deg: c.fov_deg,
            },
        }
    }

    /// Material `i` of the scene (indices are checked when it is parsed).
    pub fn material(&self, i: usize) -> &MaterialSpec {
        &self.scene.materials[i]
    }

    /// The nearest hit of `ray` with any primitive (`t > 0`).
    pub fn nearest_hit(&self, ray: &Ray) -> Option<ObjectHit> {
        let mut best: Option<ObjectHit> = None;
        for (i, o) in self.objects.iter().enumerate() {
            if let Some(h) = o.shape.hit(ray) {
                if best.is_none_or(|b| h.t < b.hit.t) {
                    best = Some(ObjectHit {
                        hit: h,
                        object: i as u32,
                    });
                }
            }
        }
        best
    }

    /// Geometric transmission from `ray.origin` over distance `dist`: the
    /// product of `transmit` of every surface crossed (0 when an opaque one
    /// is in the way). Shadow rays use it; they are not refracted (Whitted).
    pub fn transmission(&self, ray: &Ray, dist: f32) -> f32 {
        let mut r = *ray;
        let mut left = dist;
        let mut factor = 1.0;
        for _ in 0..32 {
            let Some(h) = self.nearest_hit(&r) else {
                return factor;
            };
            if h.hit.t >= left {
                return factor;
            }
            factor *= self
                .material(self.objects[h.object as usize].material)
                .transmit;
            if factor <= 0.0 {
                return 0.0;
            }
            let p = r.origin + h.hit.t * r.dir;
            let next = surfaces::leave(p, h.hit.normal, r.dir, self.extent);
            left -= (next.origin - r.origin).dot(r.dir);
            r = next;
        }
        factor
    }

    /// Image size of the scene.
    pub fn image_size(&self) -> (u32, u32) {
        (self.scene.image.width, self.scene.image.height)
    }
}

/// A volume as loaded: held whole, or read through a brick cache.
enum Loaded {
    Memory(Volume),
    Bricks(Arc<crate::bricked::BrickCache>),
}

impl Loaded {
    fn dims(&self) -> [u32; 3] {
        match self {
            Loaded::Memory(v) => v.dims,
            Loaded::Bricks(c) => c.layout().dims,
        }
    }

    fn spacing(&self) -> [f32; 3] {
        match self {
            Loaded::Memory(v) => v.spacing,
            Loaded::Bricks(c) => c.layout().spacing,
        }
    }

    /// The finite values' range (`None`: none is finite).
    fn value_range(&self) -> Result<Option<(f32, f32)>> {
        Ok(match self {
            Loaded::Memory(vol) => {
                let vals = vol.scalar_values()?;
                let finite = vals.iter().copied().filter(|v| v.is_finite());
                let lo = finite.clone().fold(f32::INFINITY, f32::min);
                let hi = finite.fold(f32::NEG_INFINITY, f32::max);
                lo.is_finite().then_some((lo, hi))
            }
            Loaded::Bricks(c) => c.source().ranges().value_range(),
        })
    }
}

/// Bytes a volume of `dims` takes held whole (its values as `f32`).
fn held_bytes(dims: [u32; 3]) -> u64 {
    dims.iter().map(|&d| u64::from(d)).product::<u64>() * 4
}

fn load_volume<'a>(
    spec: &'a VolumeSpec,
    base: &Path,
    memory: u64,
) -> Result<(Loaded, &'a VolumeSpec)> {
    if !(spec.voxel_size.is_finite() && spec.voxel_size > 0.0) {
        return Err(Error::invalid("voxel_size", "must be > 0"));
    }
    if let Some(rest) = spec.source.strip_prefix("procedural:") {
        let parts: Vec<&str> = rest.split(':').collect();
        let num = |s: &str| -> Result<u64> {
            s.parse()
                .map_err(|_| Error::invalid("source", format!("`{s}` is not a number")))
        };
        let vol = match parts.as_slice() {
            ["demo", n] => procedural::demo(num(n)?.clamp(2, 512) as u32),
            ["cloud", n, seed] => procedural::cloud(num(n)?.clamp(2, 512) as u32, num(seed)?),
            _ => {
                return Err(Error::invalid(
                    "source",
                    "procedural sources are `procedural:demo:N` and `procedural:cloud:N:SEED`",
                ))
            }
        };
        return Ok((Loaded::Memory(vol), spec));
    }
    let path = base.join(&spec.source);
    if path.join("manifest.json").is_file() {
        let store = Store::open(&path)?;
        let m = &store.manifest;
        if held_bytes(m.dims) > memory {
            // Larger than memory: read through the store's own bricks.
            let bricks: Arc<dyn BrickSource> = Arc::new(StoreBricks::open(&path)?);
            let voxel = bricks.layout().voxel;
            if matches!(voxel, VoxelType::Rgb8 | VoxelType::Rgba8) {
                // As a volume held whole is refused (`Volume::scalar_values`).
                return Err(Error::invalid(
                    "source",
                    format!("{voxel} volumes are not scalar: pick a channel first"),
                ));
            }
            let least = crate::bricked::BrickCache::least_budget(bricks.layout());
            if memory / 2 < least {
                return Err(Error::invalid(
                    "memory",
                    format!(
                        "{} is larger than --memory ({memory} bytes) and is read through a brick \
                         cache of half of it, which needs at least {least} bytes: raise --memory \
                         to at least {}",
                        path.display(),
                        2 * least
                    ),
                ));
            }
            let cache = crate::bricked::BrickCache::new(bricks, memory / 2)?;
            return Ok((Loaded::Bricks(Arc::new(cache)), spec));
        }
        let mut data = None;
        for z in 0..m.dims[2] {
            let (slice, _) = store.read_slice(z)?;
            match &mut data {
                None => data = Some(slice),
                Some(d) => d.extend(&slice)?,
            }
        }
        let data = data.ok_or_else(|| Error::invalid("source", "the store has no slices"))?;
        return Ok((Loaded::Memory(Volume::new(m.dims, m.spacing, data)?), spec));
    }
    let raw = match (spec.dims, &spec.voxel) {
        (Some(dims), Some(voxel)) => Some(RawLayout {
            dims,
            voxel: voxel.parse()?,
            endian: spec.endian.as_deref().unwrap_or("little").parse()?,
            offset: spec.offset,
            spacing: [1.0; 3],
        }),
        (None, None) => None,
        _ => {
            return Err(Error::invalid(
                "dims",
                "raw volumes need both `dims` and `voxel`",
            ))
        }
    };
    let mut src = open_source_with(&path, raw, [1.0; 3])?;
    let need = held_bytes(src.dims());
    if need > memory {
        return Err(Error::invalid(
            "memory",
            format!(
                "{} holds {need} bytes of values, more than the {memory} bytes of --memory: \
                 prep it into a store (`flexblock prep {} --out VOLUME.store`), which is traced \
                 through a bounded brick cache",
                path.display(),
                path.display()
            ),
        ));
    }
    Ok((Loaded::Memory(Volume::load(src.as_mut())?), spec))
}

fn place_volume(
    i: usize,
    vol: Loaded,
    spec: &VolumeSpec,
    step: f32,
    base: &Path,
) -> Result<SceneVolume> {
    let dims = vol.dims();
    let spacing = Vec3::from(vol.spacing()) * spec.voxel_size;
    let extent = (Vec3::new(dims[0] as f32, dims[1] as f32, dims[2] as f32) - 1.0) * spacing;
    let geometry = VolumeGeometry {
        dims,
        spacing,
        origin: Vec3::from(spec.center) - 0.5 * extent,
    };
    // The data range presets spread over: `tf_range`, else the volume's.
    let range = || -> Result<(f32, f32)> {
        if let Some([lo, hi]) = spec.tf_range {
            return Ok((lo, hi));
        }
        Ok(vol.value_range()?.unwrap_or((0.0, 1.0)))
    };
    let tf = if TransferFunction::is_file_spec(&spec.transfer_function) {
        TransferFunction::load_in(&base.join(&spec.transfer_function), range)?
    } else {
        let (lo, hi) = range()?;
        TransferFunction::preset(&spec.transfer_function, lo, hi)?
    };
    let mut settings = RaycastSettings::for_spacing(geometry.min_spacing());
    settings.step = step;
    settings.ert_threshold = 1.0;
    settings.shading = spec.shading.then(Phong::default);
    settings.clip = crate::Clip::from_voxels(&geometry, spec.clip_box, spec.clip_plane)
        .map_err(|e| Error::invalid("clip_box / clip_plane", format!("volume {i}: {e}")))?;
    let data = match &vol {
        Loaded::Memory(v) => Reference::new(v, geometry)?,
        Loaded::Bricks(c) => Reference::from_bricks(Arc::clone(c), geometry)?,
    };
    let name = format!("volume {i} ({})", spec.source);
    let mut v = SceneVolume {
        name,
        bounds: geometry.bounds(),
        data,
        tf,
        settings,
        unshaded: RaycastSettings {
            shading: None,
            ..settings
        },
        iso: spec.iso(),
        volume_shadows: spec.volume_shadows,
        blocks: EmptyBlocks::default(),
        store: Some(base.join(&spec.source)).filter(|p| {
            !spec.source.starts_with("procedural:") && p.join("manifest.json").is_file()
        }),
        bricks: OnceLock::new(),
    };
    if let Loaded::Bricks(c) = &vol {
        // The GPU tracer's cells come from the same bricks.
        let _ = v.bricks.set(Arc::clone(c.source()));
    }
    v.blocks = EmptyBlocks::new(&v);
    Ok(v)
}

fn build_object(o: &ObjectSpec) -> Result<Object> {
    let v = Vec3::from;
    let (shape, material) = match *o {
        ObjectSpec::Plane {
            point,
            normal,
            material,
        } => {
            let n = v(normal);
            if n.length() == 0.0 || !n.is_finite() {
                return Err(Error::invalid("objects", "plane normal must be non-zero"));
            }
            (
                Shape::Plane {
                    point: v(point),
                    normal: n.normalize(),
                },
                material,
            )
        }
        ObjectSpec::Rectangle {
            corner,
            edge_u,
            edge_v,
            material,
            two_sided,
        } => {
            if v(edge_u).cross(v(edge_v)).length() == 0.0 {
                return Err(Error::invalid(
                    "objects",
                    "rectangle edges must not be parallel or zero",
                ));
            }
            (
                Shape::Rectangle {
                    corner: v(corner),
                    u: v(edge_u),
                    v: v(edge_v),
                    two_sided,
                },
                material,
            )
        }
        ObjectSpec::Sphere {
            center,
            radius,
            material,
        } => {
            if !(radius.is_finite() && radius > 0.0) {
                return Err(Error::invalid("objects", "sphere radius must be > 0"));
            }
            (
                Shape::Sphere {
                    center: v(center),
                    radius,
                },
                material,
            )
        }
        ObjectSpec::Box { min, max, material } => {
            if !v(min).cmplt(v(max)).all() {
                return Err(Error::invalid(
                    "objects",
                    "box min must be below max on every axis",
                ));
            }
            (
                Shape::Box {
                    min: v(min),
                    max: v(max),
                },
                material,
            )
        }
    };
    Ok(Object { shape, material })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_sided_rectangles_exist_only_from_the_front() {
        let text = r#"
            [image]
            width = 4
            height = 4
            [camera]
            eye = [0, 0, 5]
            target = [0, 0, 0]
            [[materials]]
            reflect = 1.0
            [[objects]]
            kind = "rectangle"
            corner = [-1, -1, 0]
            edge_u = [2, 0, 0]
            edge_v = [0, 2, 0]
            material = 0
            two_sided = false
        "#;
        let w = World::build(
            &SceneFile::parse(text, "t.toml").expect("scene"),
            Path::new("."),
        )
        .expect("world");
        let front = Ray {
            origin: Vec3::new(0.0, 0.0, 5.0),
            dir: -Vec3::Z,
        };
        let back = Ray {
            origin: Vec3::new(0.0, 0.0, -5.0),
            dir: Vec3::Z,
        };
        assert_eq!(w.nearest_hit(&front).map(|h| h.hit.t), Some(5.0));
        assert!(w.nearest_hit(&back).is_none());
        let two = World::build(
            &SceneFile::parse(&text.replace("two_sided = false", ""), "t.toml").expect("scene"),
            Path::new("."),
        )
        .expect("world");
        assert!(two.nearest_hit(&back).is_some());
    }
}
