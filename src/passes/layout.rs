//! The structs the passes share with the shaders, generated from
//! `src/layout/shared.rs` (every field offset asserted there), and the
//! hit record's mirrors from `src/layout/record.rs`.

pub use crate::layout::{
    BvhStatus, GeometryEntry, InstanceEntry, PushConstants, FLAG_ALL_HITS, FLAG_COUNTS_ONLY,
    FLAG_CSR, FLAG_LIVE_TILES, FLAG_MERGE, FLAG_REPEATS, FLAG_SPREAD, SPILL_HEADER_SIZE,
};

/// Bytes of [`PushConstants`]: the least maxPushConstantsSize a device
/// may have.
pub const PUSH_CONSTANT_SIZE: usize = 128;
const _: () = assert!(std::mem::size_of::<PushConstants>() == PUSH_CONSTANT_SIZE);

impl InstanceEntry {
    pub fn new(transform: &glam::DAffine3, first_geometry: u32) -> Self {
        let m = transform.matrix3;
        let c = [m.x_axis, m.y_axis, m.z_axis];
        let mut rows = [[0f32; 4]; 3];
        for (r, row) in rows.iter_mut().enumerate() {
            for k in 0..3 {
                row[k] = c[k][r] as f32;
            }
            row[3] = transform.translation[r] as f32;
        }
        Self {
            rows,
            first_geometry,
            pad: [0; 3],
        }
    }
}

// The stored hit records, generated from src/layout/record.rs.
include!(concat!(env!("OUT_DIR"), "/record.rs"));
