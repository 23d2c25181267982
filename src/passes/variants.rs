//! The one table of shader variants, shared by `build.rs` (which compiles every
//! entry) and the passes (which look entries up by name). Structural variants
//! are `#define`s on one GLSL body, never copied files.
//!
//! This file is also compiled by `build.rs` through `#[path]`, so it must only
//! use `std`.

/// Hit layouts: array of structures or structure of arrays (paper §2.2).
pub const LAYOUT_DEFINES: [&str; 2] = ["LAYOUT_AOS", "LAYOUT_SOA"];
/// Sort modes of the gather: progressive insertion sort in any-hit, or
/// unsorted gathering (sorted afterwards by the post pass, or not at all).
pub const SORT_DEFINES: [&str; 2] = ["SORT_PROGRESSIVE", "SORT_UNSORTED"];
/// Optional record fields.
pub const BARY_DEFINES: [&str; 2] = ["BARY_OFF", "BARY_ON"];
/// Keep-N (ignore every candidate), N-closest with node culling (accept the
/// N-th of a full buffer), and the tie probe that follows culling.
pub const MODE_DEFINES: [&str; 3] = ["MODE_KEEP", "MODE_CULL", "MODE_PROBE"];

/// Whether a stage may use subgroup ballots, on where the device has them
/// there: sorts measure their SIMD utilisation (`SORT_STEP` in
/// multihit.glsl), compute kernels share out tiles on CPU devices
/// (tiles.glsl).
pub const SIMD_DEFINES: [&str; 2] = ["SIMD_OFF", "SIMD_ON"];

/// The compute backend: the ray-query gather body over the library's own
/// BVH (shaders/include/bvh.glsl) instead of a ray query.
pub const OWN_BVH: &str = "OWN_BVH";
/// The compute backend's traversal: each lane walks its own ray, or the
/// lanes of a subgroup walk the tree together (packet).
pub const BVH_DEFINES: [&str; 2] = ["BVH_LANE", "BVH_PACKET"];

/// One shader to compile: a source under `shaders/`, its stage (by file
/// extension) and the defines that select the variant.
#[derive(Debug, Clone)]
pub struct ShaderVariant {
    pub file: &'static str,
    pub defines: Vec<&'static str>,
}

impl ShaderVariant {
    pub fn name(&self) -> String {
        variant_name(self.file, &self.defines)
    }
}

/// The lookup key of a compiled variant.
pub fn variant_name(file: &str, defines: &[&str]) -> String {
    let mut s = file.to_string();
    for d in defines {
        s.push('+');
        s.push_str(d);
    }
    s
}

/// Every variant the library can use.
pub fn shader_variants() -> Vec<ShaderVariant> {
    let mut v = Vec::new();
    let push = |v: &mut Vec<ShaderVariant>, file, defines: &[&'static str]| {
        v.push(ShaderVariant {
            file,
            defines: defines.to_vec(),
        })
    };
    push(&mut v, "gather/gather.rmiss", &[]);
    push(&mut v, "scan/scan.comp", &[]);
    for layout in LAYOUT_DEFINES {
        for bary in BARY_DEFINES {
            push(&mut v, "gather/firsthit.rgen", &[layout, bary]);
            push(&mut v, "gather/nexthit.rgen", &[layout, bary]);
            push(&mut v, "gather/nexthit.rahit", &[layout, bary]);
            push(&mut v, "gather/eps.rgen", &[layout, bary]);
            for simd in SIMD_DEFINES {
                push(&mut v, "query/nexthit.comp", &[layout, bary, simd]);
                push(&mut v, "query/eps.comp", &[layout, bary, simd]);
                for bvh in BVH_DEFINES {
                    push(
                        &mut v,
                        "query/nexthit.comp",
                        &[layout, bary, simd, OWN_BVH, bvh],
                    );
                    push(
                        &mut v,
                        "query/eps.comp",
                        &[layout, bary, simd, OWN_BVH, bvh],
                    );
                }
            }
            push(&mut v, "gather/firsthit.rchit", &[layout, bary]);
            for simd in SIMD_DEFINES {
                push(&mut v, "sort/selection_sort.comp", &[layout, bary, simd]);
            }
            for sort in SORT_DEFINES {
                for mode in MODE_DEFINES {
                    // One gather body, two entry points: pipeline and ray query.
                    push(&mut v, "gather/gather.rgen", &[layout, sort, bary, mode]);
                    for simd in SIMD_DEFINES {
                        push(
                            &mut v,
                            "gather/gather.rahit",
                            &[layout, sort, bary, mode, simd],
                        );
                        push(
                            &mut v,
                            "query/gather.comp",
                            &[layout, sort, bary, mode, simd],
                        );
                        // The compute backend: its own BVH, same body.
                        for bvh in BVH_DEFINES {
                            push(
                                &mut v,
                                "query/gather.comp",
                                &[layout, sort, bary, mode, simd, OWN_BVH, bvh],
                            );
                        }
                    }
                }
            }
        }
    }
    v
}

/// The WGSL ray-query gather kernel's variants (`shaders/wgsl/gather.wgsl`),
/// named with the same defines as the GLSL body; build.rs turns them into
/// naga `override` values. No barycentrics in the WGSL kernel.
pub fn wgsl_variants() -> Vec<ShaderVariant> {
    let mut v = Vec::new();
    for layout in LAYOUT_DEFINES {
        for sort in SORT_DEFINES {
            for mode in MODE_DEFINES {
                v.push(ShaderVariant {
                    file: "wgsl/gather.wgsl",
                    defines: vec![layout, sort, BARY_DEFINES[0], mode],
                });
            }
        }
    }
    v
}
