//! The GPU side of flexblock (ash + gpu-allocator): device, memory,
//! profiler and passes. It consumes the plain data of `partition` and
//! `raytrace` and never parses volume files.
