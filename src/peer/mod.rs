//! Peers: other engines run on the same triangles and rays, to compare
//! with. Each is optional and behind a cargo feature, never needed to
//! trace.

#[cfg(feature = "embree")]
pub mod embree;
