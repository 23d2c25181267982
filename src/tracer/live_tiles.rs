//! The 8x8 ray tiles of a launch that can meet the scene at all. A CPU
//! device pays for every ray it is handed, even one that misses the root
//! box: a 512x512 launch whose rays all miss m35 took 5 ms of lavapipe
//! and 5 more of readback. Most of a camera image misses the model (m35
//! 56 % of the 8x8 tiles miss its root box, truck 74 %, tank_car 80 %;
//! m35 85 % have no hit), so the host finds, per tile, whether any of its
//! rays can enter the BVH's top levels (`TileCut`: the root box, then
//! down the tree to the nodes `CUT_DEPTH` levels below it); the kernel
//! takes only the tiles listed (`FLAG_LIVE_TILES`,
//! shaders/include/tiles.glsl) and the readback writes the statistics a
//! ray that enters nothing gets (`DEAD_STATS`).
//!
//! The test is conservative: a tile is skipped only where no ray of it
//! comes within a margin of a box (far more than the f32 rounding of the
//! kernel's tests) over its whole interval, so no hit is lost; rays near
//! a box's edge keep their tile. Every point of a triangle a kernel can
//! hit lies in a leaf's box (with spatial splits, the leaf holding that
//! part of it), so in a box of the cut and in each box above it.

use crate::bvh::BvhNode;
use crate::hits::{RayStats, SortSimd};
use crate::query::{Backend, Output, Query, SortMode};
use crate::Ray;
use glam::{DVec3, Vec3A};
use rayon::prelude::*;

/// What the compute kernels write for a ray that enters no node: nothing
/// found, one pass, nothing committed (`gather_end` of `gather_begin`'s
/// state, shaders/include/insert.glsl; eps.comp's and nexthit.comp's
/// one search that finds nothing).
pub(super) const DEAD_STATS: RayStats = RayStats {
    count: 0,
    found: 0,
    swaps: 0,
    candidates: 0,
    flags: 0,
    passes: 1,
    committed: f32::INFINITY,
    simd: SortSimd {
        steps: 0,
        groups: 0.0,
        full: 0.0,
    },
};

/// Margin around the box, relative to the scale of the box's and the
/// rays' coordinates: the kernel's f32 tests err by a few ulps (about
/// 1e-7 of that scale).
const MARGIN: f64 = 1e-5;

/// A launch's tiles, and which of them are traced.
pub(super) struct LiveTiles {
    /// The traced tiles' indices (row by row, as the tile counter takes
    /// them: `y * across + x` in tiles).
    pub list: Vec<u32>,
    /// Per tile, whether it is traced.
    live: Vec<bool>,
    /// Tiles per row of tiles, and rays per row of the launch grid.
    across: usize,
    width: usize,
}

impl LiveTiles {
    /// The tiles of `rays` launched as rows of `width` (the kernel's grid)
    /// that may meet a box of `cut` it can reach.
    pub fn find(rays: &[Ray], width: u32, cut: &TileCut) -> Self {
        let width = width.max(1) as usize;
        let across = width.div_ceil(8);
        let rows = rays.len().div_ceil(width);
        // One row of tiles (8 rows of rays) per task.
        let live: Vec<bool> = (0..rows.div_ceil(8))
            .into_par_iter()
            .flat_map_iter(|ty| {
                let mut stack = Vec::new();
                (0..across).map(move |tx| {
                    let x = 8 * tx..(8 * tx + 8).min(width);
                    let rows = (8 * ty..(8 * ty + 8).min(rows)).map(|y| {
                        let row = y * width;
                        rays.get(row + x.start..(row + x.end).min(rays.len()))
                            .unwrap_or(&[])
                    });
                    Bundle::of(rows, cut.scale).is_some_and(|b| cut.reached(&b, &mut stack))
                })
            })
            .collect();
        let list = live
            .iter()
            .enumerate()
            .filter(|(_, &l)| l)
            .map(|(t, _)| t as u32)
            .collect();
        Self {
            list,
            live,
            across,
            width,
        }
    }

    /// The tile buffer's words (tiles.glsl): the two counters, the number
    /// of tiles traced, their indices.
    pub fn words(&self) -> Vec<u32> {
        let mut words = Vec::with_capacity(3 + self.list.len());
        words.extend([0, 0, self.list.len() as u32]);
        words.extend_from_slice(&self.list);
        words
    }

    /// Tiles in the launch grid.
    #[cfg(test)]
    pub fn tiles(&self) -> usize {
        self.live.len()
    }

    /// A walk over the launch's rays from `ray` on, saying of each whether
    /// its tile is traced: one step each, no division per ray (the
    /// readback asks for every ray).
    pub fn walk(&self, ray: usize) -> TileWalk<'_> {
        let (y, x) = (ray / self.width, ray % self.width);
        TileWalk { tiles: self, x, y }
    }
}

/// See [`LiveTiles::walk`].
pub(super) struct TileWalk<'a> {
    tiles: &'a LiveTiles,
    x: usize,
    y: usize,
}

impl TileWalk<'_> {
    /// Whether the current ray's tile is traced; then on to the next ray.
    #[inline]
    pub fn next_traced(&mut self) -> bool {
        let t = self.tiles;
        let live = t.live[(self.y / 8) * t.across + self.x / 8];
        self.x += 1;
        if self.x == t.width {
            self.x = 0;
            self.y += 1;
        }
        live
    }
}

/// The bounds of a set of rays (origins in a box O, directions in a box
/// D, tmax at most T), with the margin their tests get. Over them the
/// points o + t d with t >= 0 span, per axis a, [O_lo + t D_lo, O_hi + t
/// D_hi] (t >= 0 scales the direction bounds without swapping them); that
/// meets a box [lo, hi] where O_lo + t D_lo <= hi and O_hi + t D_hi >= lo,
/// each a half-line of t. Where no t in [0, T] satisfies all six, no ray
/// of the set can enter the box. A superset of the rays' own t sets, so
/// sound; tight for the narrow bundles of a camera tile.
struct Bundle {
    olo: DVec3,
    ohi: DVec3,
    dlo: DVec3,
    dhi: DVec3,
    tmax: f64,
    margin: f64,
}

impl Bundle {
    /// The bounds of `rays` (given as runs), None where there are none
    /// with an interval; `scale`: the largest coordinate of the boxes
    /// they will be tested against.
    fn of<'a>(runs: impl Iterator<Item = &'a [Ray]>, scale: f64) -> Option<Self> {
        // Four-wide min and max (glam's Vec3A): the f32 arrays' per-axis
        // loop through a flattened iterator took 3.7 % of a warm call's
        // CPU time on tank_car at 512x512.
        let (mut olo, mut ohi) = (Vec3A::INFINITY, Vec3A::NEG_INFINITY);
        let (mut dlo, mut dhi) = (Vec3A::INFINITY, Vec3A::NEG_INFINITY);
        let mut tmax = f32::NEG_INFINITY;
        for run in runs {
            for r in run {
                let (o, d) = (Vec3A::from(r.origin), Vec3A::from(r.dir));
                olo = olo.min(o);
                ohi = ohi.max(o);
                dlo = dlo.min(d);
                dhi = dhi.max(d);
                tmax = tmax.max(r.tmax);
            }
        }
        if tmax < 0.0 {
            // No rays (or none with an interval).
            return None;
        }
        let v = |a: Vec3A| DVec3::new(f64::from(a.x), f64::from(a.y), f64::from(a.z));
        let (olo, ohi) = (v(olo), v(ohi));
        Some(Self {
            olo,
            ohi,
            dlo: v(dlo),
            dhi: v(dhi),
            tmax: f64::from(tmax) * (1.0 + MARGIN),
            margin: MARGIN * scale.max(olo.abs().max(ohi.abs()).max_element()) + f64::MIN_POSITIVE,
        })
    }

    /// Whether any of the rays may pass within the margin of `lo..hi`
    /// over its interval.
    fn may_enter(&self, lo: DVec3, hi: DVec3) -> bool {
        let (lo, hi) = (
            lo - DVec3::splat(self.margin),
            hi + DVec3::splat(self.margin),
        );
        let (mut t0, mut t1) = (0.0f64, self.tmax);
        // a t <= b: a bound on t, or (a = 0) all t or none.
        let mut clip = |a: f64, b: f64| {
            if a > 0.0 {
                t1 = t1.min(b / a);
            } else if a < 0.0 {
                t0 = t0.max(b / a);
            } else if b < 0.0 {
                t1 = f64::NEG_INFINITY;
            }
        };
        for a in 0..3 {
            clip(self.dlo[a], hi[a] - self.olo[a]);
            clip(-self.dhi[a], self.ohi[a] - lo[a]);
        }
        t0 <= t1
    }
}

/// Levels of the own BVH the tile test descends: a tile is traced where
/// it may enter a node this deep (or a leaf, or an instance, above it).
/// The root box alone left 1,016 of m35's 1,646 traced 8x8 tiles at
/// 512x512 without a hit; to 10 levels m35 skips 3,706 tiles a call
/// instead of 2,483 (the sample's included), -5 % of a warm every-hit
/// call, havoc -9 %, truck, tank_car and ktank -2 to -3 %; 6 levels
/// skipped nearly as many (`examples/tile_skipping.rs` measures it).
const CUT_DEPTH: u32 = 10;

/// The top of the own BVH as the tile test walks it: node boxes down to
/// `CUT_DEPTH` levels, in f64.
pub(super) struct TileCut {
    /// Boxes and, for a node the test descends, its two children's
    /// indices here; the root first (none for an empty tree).
    nodes: Vec<(DVec3, DVec3, Option<[u32; 2]>)>,
    /// The root box's largest coordinate (every node's box lies inside).
    scale: f64,
}

impl TileCut {
    /// The top of the tree whose nodes are `nodes` (root first; inner
    /// nodes have `count` 0 and children `first`, `first + 1`).
    pub fn new(nodes: &[BvhNode]) -> Self {
        let v = |a: [f32; 3]| DVec3::from(a.map(f64::from));
        let root = match nodes.first() {
            Some(r) if (0..3).all(|k| r.lo[k] <= r.hi[k]) => r,
            // No triangles (the empty tree's root box is inverted): no
            // box, no tile traced.
            _ => {
                return Self {
                    nodes: Vec::new(),
                    scale: 0.0,
                }
            }
        };
        let mut cut = Self {
            nodes: vec![(v(root.lo), v(root.hi), None)],
            scale: v(root.lo).abs().max(v(root.hi).abs()).max_element(),
        };
        // (node in `nodes`, its index in the cut, its depth)
        let mut todo = vec![(0usize, 0usize, 0u32)];
        while let Some((n, at, d)) = todo.pop() {
            let node = &nodes[n];
            let first = node.first as usize;
            // A leaf or an instance (or the empty tree's root, whose box
            // nothing enters): the walk stops there.
            if node.count != 0 || d >= CUT_DEPTH || first + 1 >= nodes.len() {
                continue;
            }
            let k = cut.nodes.len() as u32;
            for c in [first, first + 1] {
                let child = &nodes[c];
                todo.push((c, cut.nodes.len(), d + 1));
                cut.nodes.push((v(child.lo), v(child.hi), None));
            }
            cut.nodes[at].2 = Some([k, k + 1]);
        }
        cut
    }

    /// A cut of one box, `lo..hi`.
    #[cfg(test)]
    pub fn from_box(lo: [f32; 3], hi: [f32; 3]) -> Self {
        let (lo, hi) = (
            DVec3::from(lo.map(f64::from)),
            DVec3::from(hi.map(f64::from)),
        );
        Self {
            nodes: vec![(lo, hi, None)],
            scale: lo.abs().max(hi.abs()).max_element(),
        }
    }

    /// Whether `b`'s rays may reach a node where the cut stops (every box
    /// above it entered); `stack`: room for the walk.
    fn reached(&self, b: &Bundle, stack: &mut Vec<u32>) -> bool {
        stack.clear();
        if !self.nodes.is_empty() {
            stack.push(0);
        }
        while let Some(n) = stack.pop() {
            let (lo, hi, children) = self.nodes[n as usize];
            if !b.may_enter(lo, hi) {
                continue;
            }
            match children {
                None => return true,
                Some(c) => stack.extend(c),
            }
        }
        false
    }
}

impl super::Tracer {
    /// The tiles of a launch of `rays` (as `width`-wide rows) that may meet
    /// the scene, where this tracer skips tiles (`set_tile_skipping`, with
    /// tiles shared out) and `query` allows it: the compute backend's
    /// kernels (each writes `DEAD_STATS` for a ray that enters no node:
    /// gather.comp, eps.comp, nexthit.comp) into fixed slots, sorted in the
    /// kernel, on the host or not at all (the post-pass sort and the
    /// exact-size count read every ray's statistics on the device). None:
    /// every tile is traced.
    pub(super) fn live_tiles(&self, query: &Query, rays: &[Ray], width: u32) -> Option<LiveTiles> {
        let own = self.own_bvh.as_ref()?;
        if !(self.skip_tiles && self.share_tiles)
            || query.backend != Backend::Compute
            || query.output != Output::Fixed
            || query.sort == SortMode::PostPass
        {
            return None;
        }
        let live = LiveTiles::find(rays, width, &own.cut);
        self.skipped_tiles.fetch_add(
            (live.live.len() - live.list.len()) as u64,
            std::sync::atomic::Ordering::Relaxed,
        );
        Some(live)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whether ray `r` meets the box over its interval, by the slab test in
    /// f64 with no margin: what no skipped tile may hold.
    fn meets(r: &Ray, lo: [f32; 3], hi: [f32; 3]) -> bool {
        let (mut t0, mut t1) = (f64::from(r.tmin), f64::from(r.tmax));
        for a in 0..3 {
            let (o, d) = (f64::from(r.origin[a]), f64::from(r.dir[a]));
            let (l, h) = (f64::from(lo[a]), f64::from(hi[a]));
            if d == 0.0 {
                if o < l || o > h {
                    return false;
                }
                continue;
            }
            let (u, v) = ((l - o) / d, (h - o) / d);
            t0 = t0.max(u.min(v));
            t1 = t1.min(u.max(v));
        }
        t0 <= t1
    }

    fn unit(seed: &mut u64) -> f32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }

    /// A pinhole camera's rays, `w` x `h`, from `eye` through a unit-wide
    /// window at distance 1 along +z, scaled by `fov`.
    fn camera(w: usize, h: usize, eye: [f32; 3], fov: f32) -> Vec<Ray> {
        let mut rays = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let u = ((x as f32 + 0.5) / w as f32 - 0.5) * fov;
                let v = ((y as f32 + 0.5) / h as f32 - 0.5) * fov;
                rays.push(Ray::new(eye, [u, v, 1.0]));
            }
        }
        rays
    }

    #[test]
    fn tiles_of_rays_that_miss_the_box_are_skipped_and_the_others_kept() {
        // A box in the middle of a wide view: its tiles and no others.
        let (lo, hi) = ([-1.0, -1.0, 10.0], [1.0, 1.0, 12.0]);
        let rays = camera(128, 64, [0.0, 0.0, 0.0], 2.0);
        let t = LiveTiles::find(&rays, 128, &TileCut::from_box(lo, hi));
        assert_eq!(t.tiles(), 16 * 8);
        assert!(
            !t.list.is_empty() && t.list.len() < t.tiles() / 4,
            "{}",
            t.list.len()
        );
        let mut walk = t.walk(0);
        for r in &rays {
            let traced = walk.next_traced();
            assert!(
                traced || !meets(r, lo, hi),
                "a ray meeting the box was skipped: {r:?}"
            );
        }
        // The walk started mid-grid agrees with one from the start.
        let (mut a, mut b) = (t.walk(0), t.walk(1000));
        let from_start: Vec<bool> = (0..rays.len()).map(|_| a.next_traced()).collect();
        assert!((1000..rays.len()).all(|i| b.next_traced() == from_start[i]));
    }

    #[test]
    fn no_ray_that_meets_the_box_is_in_a_skipped_tile() {
        // Bundles of rays, one per tile of a 37-wide launch (partial tiles
        // at its right edge): a random origin and direction per tile,
        // each ray jittered from them; some axis-parallel, some along a
        // face's plane, short and endless intervals. Every ray the exact
        // slab test says meets the box lies in a traced tile.
        let (lo, hi) = ([-1.0, -2.0, -0.5], [1.0, 2.0, 0.5]);
        let width = 37;
        let (mut met, mut skipped, mut tiles_skipped) = (0, 0, 0);
        for round in 0..4u64 {
            let mut seed = 7 + round;
            let bundles: Vec<([f32; 3], [f32; 3])> = (0..5 * 40)
                .map(|_| {
                    let o = [
                        3.0 * unit(&mut seed),
                        4.0 * unit(&mut seed),
                        2.0 * unit(&mut seed),
                    ];
                    (o, [unit(&mut seed), unit(&mut seed), unit(&mut seed)])
                })
                .collect();
            let jitter = [0.0, 1e-3, 0.05, 0.3][round as usize];
            let rays: Vec<Ray> = (0..width * 8 * 40)
                .map(|i| {
                    let (x, y) = (i % width, i / width);
                    let (o, d) = bundles[(y / 8) * 5 + x / 8];
                    let mut o = o.map(|c| c + jitter * unit(&mut seed));
                    let mut d = d.map(|c| c + jitter * unit(&mut seed));
                    match i % 7 {
                        0 => d[i % 3] = 0.0,
                        1 => {
                            // Along the plane z = hi.
                            o[2] = hi[2];
                            d[2] = 0.0;
                        }
                        _ => {}
                    }
                    if d == [0.0; 3] {
                        d = [0.0, 0.0, 1.0];
                    }
                    let mut r = Ray::new(o, d);
                    if i % 3 == 0 {
                        r.tmax = 2.0 * (unit(&mut seed) + 1.0);
                    }
                    r
                })
                .collect();
            let t = LiveTiles::find(&rays, width as u32, &TileCut::from_box(lo, hi));
            let mut walk = t.walk(0);
            for r in &rays {
                let traced = walk.next_traced();
                if meets(r, lo, hi) {
                    met += 1;
                    assert!(traced, "a ray meeting the box was skipped: {r:?}");
                }
                skipped += usize::from(!traced);
            }
            tiles_skipped += t.tiles() - t.list.len();
        }
        // The test means something: rays of both kinds, tiles of both.
        assert!(met > 1000, "{met} rays meet the box");
        assert!(tiles_skipped > 100, "{tiles_skipped} tiles skipped");
        assert!(skipped > 5000, "{skipped} rays skipped");
    }

    #[test]
    fn a_tile_grazing_the_box_within_the_margin_is_kept() {
        // Rays passing a face's plane 1e-7 of the scale outside it: the
        // kernel's f32 test may still enter the box.
        let (lo, hi) = ([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]);
        let eps = 1e-7;
        let rays: Vec<Ray> = (0..64)
            .map(|i| Ray::new([-1.0, 0.5, 1.0 + eps + i as f32 * 1e-9], [1.0, 0.0, 0.0]))
            .collect();
        assert_eq!(
            LiveTiles::find(&rays, 8, &TileCut::from_box(lo, hi)).list,
            vec![0]
        );
        // Far past the margin: skipped.
        let far: Vec<Ray> = (0..64)
            .map(|_| Ray::new([-1.0, 0.5, 1.01], [1.0, 0.0, 0.0]))
            .collect();
        assert!(LiveTiles::find(&far, 8, &TileCut::from_box(lo, hi))
            .list
            .is_empty());
        // Pointing away, or stopping short: skipped; from inside: kept.
        let away = vec![Ray::new([-1.0, 0.5, 0.5], [-1.0, 0.0, 0.0]); 64];
        assert!(LiveTiles::find(&away, 8, &TileCut::from_box(lo, hi))
            .list
            .is_empty());
        let mut short = vec![Ray::new([-1.0, 0.5, 0.5], [1.0, 0.0, 0.0]); 64];
        for r in &mut short {
            r.tmax = 0.9;
        }
        assert!(LiveTiles::find(&short, 8, &TileCut::from_box(lo, hi))
            .list
            .is_empty());
        let inside = vec![Ray::new([0.5, 0.5, 0.5], [-1.0, 0.0, 0.0]); 64];
        assert_eq!(
            LiveTiles::find(&inside, 8, &TileCut::from_box(lo, hi)).list,
            vec![0]
        );
    }

    /// A root over two leaves far apart (count 1 each), as `Bvh` lays
    /// them out.
    fn two_leaves(a: ([f32; 3], [f32; 3]), b: ([f32; 3], [f32; 3])) -> Vec<BvhNode> {
        let node = |(lo, hi): ([f32; 3], [f32; 3]), first, count| BvhNode {
            lo,
            hi,
            first,
            count,
        };
        let root = (
            [0, 1, 2].map(|k| a.0[k].min(b.0[k])),
            [0, 1, 2].map(|k| a.1[k].max(b.1[k])),
        );
        vec![node(root, 1, 0), node(a, 0, 1), node(b, 1, 1)]
    }

    #[test]
    fn tiles_between_the_boxes_below_the_root_are_skipped_and_those_meeting_one_kept() {
        // Two boxes at the left and right of the view: tiles looking
        // between them enter the root box but neither child.
        let (a, b) = (
            ([-3.0, -1.0, 10.0], [-2.8, 1.0, 12.0]),
            ([2.8, -1.0, 10.0], [3.0, 1.0, 12.0]),
        );
        let rays = camera(128, 64, [0.0, 0.0, 0.0], 1.0);
        let cut = TileCut::new(&two_leaves(a, b));
        let root = LiveTiles::find(
            &rays,
            128,
            &TileCut::from_box([-3.0, -1.0, 10.0], [3.0, 1.0, 12.0]),
        );
        let t = LiveTiles::find(&rays, 128, &cut);
        assert!(
            t.list.len() < root.list.len() / 2,
            "{} of the root box's {} tiles traced",
            t.list.len(),
            root.list.len()
        );
        assert!(t.list.iter().all(|k| root.list.contains(k)));
        let mut walk = t.walk(0);
        let mut met = 0;
        for r in &rays {
            let traced = walk.next_traced();
            if meets(r, a.0, a.1) || meets(r, b.0, b.1) {
                met += 1;
                assert!(traced, "a ray meeting a leaf's box was skipped: {r:?}");
            }
        }
        assert!(met > 100, "{met} rays meet the boxes");
        // The empty tree's root (an inverted box, count 0): nothing traced.
        let empty = [BvhNode {
            lo: [f32::INFINITY; 3],
            hi: [f32::NEG_INFINITY; 3],
            ..Default::default()
        }];
        assert!(LiveTiles::find(&rays, 128, &TileCut::new(&empty))
            .list
            .is_empty());
    }
}
