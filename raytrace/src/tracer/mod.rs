//! The CPU ray tracer (docs/algorithms.md §10): Whitted recursion over
//! emission–absorption volumes and geometry, expressed as work on per-cell
//! ray queues ([`QueueTracer`]), and a direct recursive tracer with no
//! queues ([`trace_recursive`]) that must give the same image. Both run
//! the same per-ray steps ([`kernel`]); only the order differs, and every
//! ray's contribution is independent of it.

pub mod kernel;
pub mod orbit;
mod part;
mod parts;
mod queues;
mod ray;
mod recursive;
pub mod skip;

pub use part::{cell_owner, decode_rays, encode_rays, Part, RAY_BYTES};
pub use parts::{trace_parts, PartsFrame};
pub use queues::{eye_ray, Frame, QueueTracer, TraceOptions};
pub use ray::{child_id, RayCounts, RayKind, TraceRay, SHADOW_MIN_TRANSMITTANCE};
pub use recursive::trace_recursive;
