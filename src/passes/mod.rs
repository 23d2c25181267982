//! One module per GPU pass: each owns its pipeline and records itself.
//! Shaders come from the table in `variants.rs`, compiled by `build.rs`.

mod first_hit;
mod gather;
pub mod layout;
mod query_gather;
mod sort;
pub mod variants;

pub use first_hit::FirstHitPass;
pub use gather::GatherPass;
pub use query_gather::QueryGatherPass;
pub use sort::SortPass;

use crate::error::{Error, Result};
use crate::query::{HitLayout, SortMode};

static SHADERS: &[(&str, &[u8])] = include!(concat!(env!("OUT_DIR"), "/shaders.rs"));

/// The SPIR-V of one variant.
pub(crate) fn spirv(file: &str, defines: &[&str]) -> Result<&'static [u8]> {
    let name = variants::variant_name(file, defines);
    SHADERS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, b)| *b)
        .ok_or_else(|| Error::Query(format!("no compiled shader variant {name}")))
}

pub(crate) fn layout_define(l: HitLayout) -> &'static str {
    match l {
        HitLayout::Aos => variants::LAYOUT_DEFINES[0],
        HitLayout::Soa => variants::LAYOUT_DEFINES[1],
    }
}

pub(crate) fn bary_define(on: bool) -> &'static str {
    variants::BARY_DEFINES[on as usize]
}

/// What a gather pass does with candidates (`MODE_*` in multihit.glsl).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GatherMode {
    Keep = 0,
    Cull = 1,
    Probe = 2,
}

/// Defines of the shared gather body (`insert.glsl`), in `variants.rs` order.
pub(crate) fn gather_defines(
    l: HitLayout,
    s: SortMode,
    bary: bool,
    mode: GatherMode,
) -> [&'static str; 4] {
    let sort = match s {
        SortMode::Progressive => variants::SORT_DEFINES[0],
        SortMode::PostPass | SortMode::None => variants::SORT_DEFINES[1],
    };
    [
        layout_define(l),
        sort,
        bary_define(bary),
        variants::MODE_DEFINES[mode as usize],
    ]
}
