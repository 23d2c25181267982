//! Which parts of a scene are closed solids, for the parity oracle
//! (`reference::parity`): along a ray, a closed shell that does not cut
//! itself is entered and left in turn, whatever engine found the hits.
//!
//! Per mesh: its shells (triangles connected through shared edges, after
//! welding equal positions across all the mesh's geometries) and, per
//! shell, whether it is closed — every edge of it used by exactly two of
//! its triangles, once in each direction (edge-manifold and consistently
//! wound) — and whether its winding faces out (positive enclosed volume).
//! Triangles with a repeated vertex have no area and belong to no shell.
//! An open or inconsistently wound shell is simply not checked.

use super::Mesh;
use std::collections::HashMap;

/// A triangle in no shell (a repeated vertex: zero area).
pub const NO_SHELL: u32 = u32::MAX;

/// The shells of one mesh.
#[derive(Debug, Clone, Default)]
pub struct MeshShells {
    /// Per geometry, per triangle: its shell, or [`NO_SHELL`].
    pub shell_of: Vec<Vec<u32>>,
    /// Per shell: closed and consistently wound.
    pub closed: Vec<bool>,
    /// Per shell: its winding encloses positive volume in mesh space
    /// (counter-clockwise seen from outside); meaningful where closed.
    pub outward: Vec<bool>,
}

impl MeshShells {
    pub fn new(mesh: &Mesh) -> Self {
        // Weld by exact position across geometries (+0.0 and -0.0 are one).
        let mut ids: HashMap<[u32; 3], u32> = HashMap::new();
        let mut positions: Vec<[f64; 3]> = Vec::new();
        let mut tris: Vec<[u32; 3]> = Vec::new();
        let mut shell_of: Vec<Vec<u32>> = Vec::with_capacity(mesh.geometries.len());
        let mut tri_of: Vec<(usize, usize)> = Vec::new();
        for (gi, g) in mesh.geometries.iter().enumerate() {
            let welded: Vec<u32> = g
                .positions
                .iter()
                .map(|p| {
                    let key = p.map(|c| if c == 0.0 { 0 } else { c.to_bits() });
                    *ids.entry(key).or_insert_with(|| {
                        positions.push(p.map(f64::from));
                        (positions.len() - 1) as u32
                    })
                })
                .collect();
            shell_of.push(vec![NO_SHELL; g.triangles.len()]);
            for (ti, t) in g.triangles.iter().enumerate() {
                let w = t.map(|v| welded[v as usize]);
                if w[0] != w[1] && w[1] != w[2] && w[0] != w[2] {
                    tris.push(w);
                    tri_of.push((gi, ti));
                }
            }
        }
        // Every edge use: (lower vertex, higher vertex, triangle, forward).
        let mut uses: Vec<(u32, u32, u32, bool)> = Vec::with_capacity(3 * tris.len());
        for (i, t) in tris.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                uses.push((a.min(b), a.max(b), i as u32, a < b));
            }
        }
        uses.sort_unstable();
        let mut parent: Vec<u32> = (0..tris.len() as u32).collect();
        fn find(p: &mut [u32], mut i: u32) -> u32 {
            while p[i as usize] != i {
                p[i as usize] = p[p[i as usize] as usize];
                i = p[i as usize];
            }
            i
        }
        // Triangles with an edge that is not used exactly twice, in
        // opposite directions, make their shell open.
        let mut bad_edge = vec![false; tris.len()];
        let mut s = 0;
        while s < uses.len() {
            let mut e = s + 1;
            while e < uses.len() && (uses[e].0, uses[e].1) == (uses[s].0, uses[s].1) {
                e += 1;
            }
            let manifold = e - s == 2 && uses[s].3 != uses[s + 1].3;
            for u in &uses[s..e] {
                if !manifold {
                    bad_edge[u.2 as usize] = true;
                }
                let (a, b) = (find(&mut parent, uses[s].2), find(&mut parent, u.2));
                parent[a.max(b) as usize] = a.min(b);
            }
            s = e;
        }
        let mut shell_index: HashMap<u32, u32> = HashMap::new();
        let mut closed = Vec::new();
        let mut volume: Vec<f64> = Vec::new();
        for (i, t) in tris.iter().enumerate() {
            let root = find(&mut parent, i as u32);
            let shell = *shell_index.entry(root).or_insert_with(|| {
                closed.push(true);
                volume.push(0.0);
                (closed.len() - 1) as u32
            });
            let (gi, ti) = tri_of[i];
            shell_of[gi][ti] = shell;
            closed[shell as usize] &= !bad_edge[i];
            let [a, b, c] = t.map(|v| glam::DVec3::from(positions[v as usize]));
            volume[shell as usize] += a.dot(b.cross(c));
        }
        Self {
            shell_of,
            closed,
            outward: volume.iter().map(|&v| v > 0.0).collect(),
        }
    }

    pub fn closed_shells(&self) -> usize {
        self.closed.iter().filter(|&&c| c).count()
    }

    /// Every shell closed (and at least one): the mesh is a closed solid.
    pub fn is_closed(&self) -> bool {
        !self.closed.is_empty() && self.closed.iter().all(|&c| c)
    }

    /// The closed shell of triangle `prim` of geometry `geom`, if any.
    pub fn closed_shell(&self, geom: u32, prim: u32) -> Option<u32> {
        let s = *self.shell_of.get(geom as usize)?.get(prim as usize)?;
        (s != NO_SHELL && self.closed[s as usize]).then_some(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{box_geometry, Geometry};

    fn mesh(g: Geometry) -> Mesh {
        Mesh {
            name: "m".into(),
            geometries: vec![g],
        }
    }

    #[test]
    fn a_box_is_one_closed_outward_shell() {
        let s = MeshShells::new(&mesh(box_geometry([0.0; 3], [1.0; 3]).unwrap()));
        assert_eq!(s.closed, vec![true]);
        assert_eq!(s.outward, vec![true]);
        assert!(s.is_closed());
    }

    #[test]
    fn open_flipped_and_split_shells() {
        let b = box_geometry([0.0; 3], [1.0; 3]).unwrap();
        // One face missing: open.
        let mut open = b.clone();
        open.triangles.truncate(open.triangles.len() - 2);
        assert_eq!(MeshShells::new(&mesh(open)).closed, vec![false]);
        // One triangle wound the other way: not consistently oriented.
        let mut flipped = b.clone();
        flipped.triangles[0].swap(1, 2);
        assert_eq!(MeshShells::new(&mesh(flipped)).closed, vec![false]);
        // All wound inward: closed, not outward.
        let mut inward = b.clone();
        for t in &mut inward.triangles {
            t.swap(1, 2);
        }
        let s = MeshShells::new(&mesh(inward));
        assert_eq!((s.closed[0], s.outward[0]), (true, false));
        // Two boxes in one geometry: two closed shells.
        let far = box_geometry([5.0; 3], [6.0; 3]).unwrap();
        let mut two = b.clone();
        let n = two.positions.len() as u32;
        two.positions.extend_from_slice(&far.positions);
        two.triangles
            .extend(far.triangles.iter().map(|t| t.map(|v| v + n)));
        let s = MeshShells::new(&mesh(two));
        assert_eq!(s.closed, vec![true, true]);
        assert_eq!(s.closed_shell(0, 0), Some(0));
        assert_eq!(s.closed_shell(0, 12), Some(1));
    }

    #[test]
    fn a_box_split_over_two_geometries_is_welded_closed() {
        let b = box_geometry([0.0; 3], [1.0; 3]).unwrap();
        let (first, second) = b.triangles.split_at(6);
        let g1 = Geometry::new(&b.positions, first).unwrap();
        let g2 = Geometry::new(&b.positions, second).unwrap();
        let s = MeshShells::new(&Mesh {
            name: "m".into(),
            geometries: vec![g1, g2],
        });
        assert_eq!(s.closed, vec![true]);
        // A zero-area triangle (repeated vertex) is in no shell.
        let mut degenerate = b.clone();
        degenerate.triangles.push([0, 0, 1]);
        let s = MeshShells::new(&mesh(degenerate));
        assert_eq!(s.closed, vec![true]);
        assert_eq!(s.shell_of[0][12], NO_SHELL);
    }
}
