//! Layouts the host and the shaders share, described once: `build.rs`
//! includes the descriptions (std only) and generates the GLSL, WGSL and
//! Rust declarations from them, every field offset asserted.
//!
//! - `record`: the stored hit record (its fields depend on the query);
//! - `shared.rs` (read by build.rs only): every other shared struct and
//!   constant; its Rust mirrors are here.

pub mod record;

include!(concat!(env!("OUT_DIR"), "/layout.rs"));
