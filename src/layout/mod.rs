//! Layouts the host and the shaders share, described once: `build.rs`
//! includes these files (std only) and generates the GLSL, WGSL and Rust
//! declarations from them.

pub mod record;
