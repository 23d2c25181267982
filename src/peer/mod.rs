//! Peers: other engines run on the same triangles and rays, to compare
//! with. Each is optional and behind a cargo feature, never needed to
//! trace.

#[cfg(feature = "embree")]
pub mod embree;

/// What a peer is asked for each ray, as `bench --peer embree` times it
/// (defined without the feature, so a run without the peer can name it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PeerQuery {
    /// Embree's closest hit (no filter function).
    FirstHit,
    /// Every candidate, recorded and rejected by a filter, unsorted.
    AllHits,
    /// The N closest, kept sorted by a filter that sets tfar to the N-th
    /// once it has N, so Embree culls past it.
    Closest(u32),
}
