//! The shader variants, typed: a [`Variant`] is a source under `shaders/`
//! and the options that select it, the same value for `build.rs` (which
//! compiles every one [`shader_variants`] and [`wgsl_variants`] list) and
//! for the passes (which ask for the one a query needs). Structural
//! variants are `#define`s on one GLSL body, never copied files; a
//! variant's defines and its name follow from its options.
//!
//! This file is also compiled by `build.rs` through `#[path]`, so it must only
//! use `std`.

/// A shader source under `shaders/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Source {
    GatherRgen,
    GatherRahit,
    GatherMiss,
    FirstHitRgen,
    FirstHitRchit,
    NextHitRgen,
    NextHitRahit,
    EpsRgen,
    /// The ray-query and own-BVH kernels.
    GatherComp,
    NextHitComp,
    EpsComp,
    SelectionSort,
    Scan,
    /// The WGSL ray-query gather kernel (naga).
    GatherWgsl,
}

impl Source {
    pub const fn file(self) -> &'static str {
        match self {
            Self::GatherRgen => "gather/gather.rgen",
            Self::GatherRahit => "gather/gather.rahit",
            Self::GatherMiss => "gather/gather.rmiss",
            Self::FirstHitRgen => "gather/firsthit.rgen",
            Self::FirstHitRchit => "gather/firsthit.rchit",
            Self::NextHitRgen => "gather/nexthit.rgen",
            Self::NextHitRahit => "gather/nexthit.rahit",
            Self::EpsRgen => "gather/eps.rgen",
            Self::GatherComp => "query/gather.comp",
            Self::NextHitComp => "query/nexthit.comp",
            Self::EpsComp => "query/eps.comp",
            Self::SelectionSort => "sort/selection_sort.comp",
            Self::Scan => "scan/scan.comp",
            Self::GatherWgsl => "wgsl/gather.wgsl",
        }
    }
}

/// Hit layouts: array of structures or structure of arrays (paper §2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Layout {
    Aos,
    Soa,
}

/// The gather's order: progressive insertion sort as candidates arrive,
/// unsorted (sorted afterwards by the post pass, or not at all), or every
/// candidate appended for the host to sort and merge (the compute
/// backend's all-hit gather only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Order {
    Progressive,
    Unsorted,
    Host,
}

/// What a gather does with candidates (`MODE_*` in multihit.glsl): keep-N
/// (ignore every candidate), N-closest with node culling (accept the N-th
/// of a full buffer), and the tie probe that follows culling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    Keep,
    Cull,
    Probe,
}

/// The compute backend's traversal of its own BVH: each lane walks its own
/// ray, a subgroup's lanes walk the tree together (packets), or a
/// subgroup walks one ray with a lane per child of a wide node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Walk {
    Lane,
    Packet,
    Wide,
}

/// One compiled shader: its source and options. `None`: the source has no
/// such option (or, for `own_bvh`, traverses the driver's BVH).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Variant {
    pub source: Source,
    pub layout: Option<Layout>,
    pub order: Option<Order>,
    /// Barycentrics recorded.
    pub bary: Option<bool>,
    pub mode: Option<Mode>,
    /// Subgroup ballots in this stage (sort SIMD utilisation, tile sharing).
    pub simd: Option<bool>,
    /// The compute backend: the own BVH, traversed so.
    pub own_bvh: Option<Walk>,
}

impl Variant {
    pub const fn of(source: Source) -> Self {
        Self {
            source,
            layout: None,
            order: None,
            bary: None,
            mode: None,
            simd: None,
            own_bvh: None,
        }
    }

    pub const fn layout(mut self, l: Layout) -> Self {
        self.layout = Some(l);
        self
    }

    pub const fn order(mut self, o: Order) -> Self {
        self.order = Some(o);
        self
    }

    pub const fn bary(mut self, on: bool) -> Self {
        self.bary = Some(on);
        self
    }

    pub const fn mode(mut self, m: Mode) -> Self {
        self.mode = Some(m);
        self
    }

    pub const fn simd(mut self, on: bool) -> Self {
        self.simd = Some(on);
        self
    }

    pub const fn own_bvh(mut self, w: Walk) -> Self {
        self.own_bvh = Some(w);
        self
    }

    /// The `#define`s the source is compiled with, in a fixed order.
    pub fn defines(&self) -> Vec<&'static str> {
        let mut d = Vec::new();
        if let Some(l) = self.layout {
            d.push(match l {
                Layout::Aos => "LAYOUT_AOS",
                Layout::Soa => "LAYOUT_SOA",
            });
        }
        if let Some(o) = self.order {
            d.push(match o {
                Order::Progressive => "SORT_PROGRESSIVE",
                Order::Unsorted => "SORT_UNSORTED",
                Order::Host => "SORT_HOST",
            });
        }
        if let Some(b) = self.bary {
            d.push(if b { "BARY_ON" } else { "BARY_OFF" });
        }
        if let Some(m) = self.mode {
            d.push(match m {
                Mode::Keep => "MODE_KEEP",
                Mode::Cull => "MODE_CULL",
                Mode::Probe => "MODE_PROBE",
            });
        }
        if let Some(s) = self.simd {
            d.push(if s { "SIMD_ON" } else { "SIMD_OFF" });
        }
        if let Some(w) = self.own_bvh {
            d.push("OWN_BVH");
            d.push(match w {
                Walk::Lane => "BVH_LANE",
                Walk::Packet => "BVH_PACKET",
                Walk::Wide => "BVH_WIDE",
            });
        }
        d
    }

    /// The name it is compiled and found under: the file, then `+DEFINE`s.
    pub fn name(&self) -> String {
        let mut s = self.source.file().to_string();
        for d in self.defines() {
            s.push('+');
            s.push_str(d);
        }
        s
    }
}

// The lists below are what build.rs compiles; the library reads them in
// its tests only (`passes::tests`).
#[cfg_attr(not(test), allow(dead_code))]
const LAYOUTS: [Layout; 2] = [Layout::Aos, Layout::Soa];
#[cfg_attr(not(test), allow(dead_code))]
const ORDERS: [Order; 2] = [Order::Progressive, Order::Unsorted];
#[cfg_attr(not(test), allow(dead_code))]
const MODES: [Mode; 3] = [Mode::Keep, Mode::Cull, Mode::Probe];
#[cfg_attr(not(test), allow(dead_code))]
const WALKS: [Walk; 3] = [Walk::Lane, Walk::Packet, Walk::Wide];
#[cfg_attr(not(test), allow(dead_code))]
const BOOLS: [bool; 2] = [false, true];

/// The walks compiled with or without ballots: the wide walk needs them.
#[cfg_attr(not(test), allow(dead_code))]
fn walks(simd: bool) -> &'static [Walk] {
    if simd {
        &WALKS
    } else {
        &WALKS[..2]
    }
}

#[cfg_attr(not(test), allow(dead_code))]
/// Every GLSL variant the library can use (build.rs compiles each).
pub fn shader_variants() -> Vec<Variant> {
    use Source::*;
    let mut v = vec![Variant::of(GatherMiss), Variant::of(Scan)];
    for layout in LAYOUTS {
        for bary in BOOLS {
            let base = |s| Variant::of(s).layout(layout).bary(bary);
            for s in [
                FirstHitRgen,
                FirstHitRchit,
                NextHitRgen,
                NextHitRahit,
                EpsRgen,
            ] {
                v.push(base(s));
            }
            for simd in BOOLS {
                v.push(base(SelectionSort).simd(simd));
                for s in [NextHitComp, EpsComp] {
                    v.push(base(s).simd(simd));
                    for &walk in walks(simd) {
                        v.push(base(s).simd(simd).own_bvh(walk));
                    }
                }
            }
            for order in ORDERS {
                for mode in MODES {
                    // One gather body, three entry points: pipeline, ray
                    // query, own BVH.
                    let g = |s| base(s).order(order).mode(mode);
                    v.push(g(GatherRgen));
                    for simd in BOOLS {
                        v.push(g(GatherRahit).simd(simd));
                        v.push(g(GatherComp).simd(simd));
                        for &walk in walks(simd) {
                            v.push(g(GatherComp).simd(simd).own_bvh(walk));
                        }
                    }
                }
            }
            // Host sorting: the own BVH's keep-all gather only.
            for simd in BOOLS {
                for &walk in walks(simd) {
                    v.push(
                        base(GatherComp)
                            .order(Order::Host)
                            .mode(Mode::Keep)
                            .simd(simd)
                            .own_bvh(walk),
                    );
                }
            }
        }
    }
    v
}

#[cfg_attr(not(test), allow(dead_code))]
/// The WGSL gather kernel's variants: build.rs turns their options into
/// naga `override` values. No barycentrics in the WGSL kernel.
pub fn wgsl_variants() -> Vec<Variant> {
    let mut v = Vec::new();
    for layout in LAYOUTS {
        for order in ORDERS {
            for mode in MODES {
                v.push(
                    Variant::of(Source::GatherWgsl)
                        .layout(layout)
                        .order(order)
                        .bary(false)
                        .mode(mode),
                );
            }
        }
    }
    v
}
