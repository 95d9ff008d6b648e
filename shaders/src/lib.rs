//! flexblock's GLSL, compiled to SPIR-V at build time, and the host mirrors
//! of the structs shared with shaders.
