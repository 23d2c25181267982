//! The own BVH kept on disk (`BuildOptions::bvh_cache`), so a process that
//! traces a scene it has traced before loads its BVH instead of building
//! it again (m35: 88-140 ms of host time per process).
//!
//! One file per scene and build options, named by a BLAKE3 hash of both
//! (every vertex, triangle, instance transform, the options, the library
//! version and the builders' sources), in `$XDG_CACHE_HOME/multihit/bvh` (else
//! `~/.cache/multihit/bvh`). A file is used only when its header names the
//! same hash, its payload matches the checksum beside it, and the tree
//! passes [`check`] (every index in range, every node the child of one
//! parent at a lower index, so no walk can loop or run out of bounds);
//! anything else is ignored with a warning and rebuilt. Off with
//! `MULTIHIT_NO_CACHE=1`. The folder is trimmed to [`MAX_BYTES`], oldest
//! files first.

use super::build::MAX_LEAF;
use super::{
    Bvh, BvhInstance, BvhNode, BvhTri, Instancing, Splits, CURRENT_INSTANCE, INSTANCE_LEAF,
};
use crate::scene::Scene;
use std::path::{Path, PathBuf};

/// Bumped whenever the file layout or the BVH records change.
const FORMAT: u32 = 1;
const MAGIC: &[u8; 8] = b"MHBVH\0\0\0";
/// Magic, format, 4 counts (u64), build ms (f64), key, checksum.
const HEADER: usize = 8 + 4 + 4 * 8 + 8 + 32 + 32;
/// The cache folder's size limit.
pub const MAX_BYTES: u64 = 1 << 30;

/// The folder: `$XDG_CACHE_HOME/multihit/bvh` or `~/.cache/multihit/bvh`;
/// None when `MULTIHIT_NO_CACHE=1` or neither is set.
pub fn folder() -> Option<PathBuf> {
    if crate::cache_dir::caches_off() {
        return None;
    }
    Some(crate::cache_dir::cache_dir()?.join("bvh"))
}

/// The sources that decide what a stored tree means (its records and how
/// the builders lay them out): any change to them misses every old file,
/// so a file is never read with another build's rules.
const SOURCES: &[&str] = &[
    include_str!("mod.rs"),
    include_str!("build.rs"),
    include_str!("spatial.rs"),
    include_str!("two_level.rs"),
    include_str!("cache.rs"),
    include_str!("../layout/shared.rs"),
];

/// What a BVH is built from: the scene's geometry and the options.
pub fn key(scene: &Scene, instancing: Instancing, splits: Splits, leaf: usize) -> [u8; 32] {
    let mut h = blake3::Hasher::new();
    h.update(MAGIC);
    h.update(&FORMAT.to_le_bytes());
    h.update(env!("CARGO_PKG_VERSION").as_bytes());
    for src in SOURCES {
        h.update(src.as_bytes());
    }
    h.update(format!("{:?} {:?} {leaf}", instancing.two_level(scene), splits).as_bytes());
    h.update(&(scene.meshes.len() as u64).to_le_bytes());
    for mesh in &scene.meshes {
        h.update(&(mesh.geometries.len() as u64).to_le_bytes());
        for g in &mesh.geometries {
            h.update(&(g.positions.len() as u64).to_le_bytes());
            h.update(bytemuck::cast_slice(&g.positions));
            h.update(&(g.triangles.len() as u64).to_le_bytes());
            h.update(bytemuck::cast_slice(&g.triangles));
        }
    }
    h.update(&(scene.instances.len() as u64).to_le_bytes());
    for inst in &scene.instances {
        h.update(&(inst.mesh as u64).to_le_bytes());
        h.update(bytemuck::cast_slice(&inst.transform.to_cols_array()));
    }
    *h.finalize().as_bytes()
}

fn file(dir: &Path, key: &[u8; 32]) -> PathBuf {
    let name: String = key[..16].iter().map(|b| format!("{b:02x}")).collect();
    dir.join(format!("{name}.bvh"))
}

/// The BVH stored for `key` in `dir`, if a good one is there; a file that
/// is there and not good is reported on stderr and left to be replaced.
pub fn load(dir: &Path, key: &[u8; 32], scene: &Scene) -> Option<Bvh> {
    let path = file(dir, key);
    let data = std::fs::read(&path).ok()?;
    match decode(&data, key).and_then(|bvh| check(&bvh, scene).map(|()| bvh)) {
        Ok(bvh) => Some(bvh),
        Err(why) => {
            eprintln!(
                "warning: ignoring the cached BVH {} ({why}); building it again",
                path.display()
            );
            None
        }
    }
}

/// Stores `bvh` for `key` in `dir` (written beside and renamed, so a
/// reader never sees half a file), then trims the folder. Failures only
/// warn: the cache is an optimisation.
pub fn save(dir: &Path, key: &[u8; 32], bvh: &Bvh) {
    let path = file(dir, key);
    let write = || -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        // One name per writer (process and call), so two never share one.
        static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tmp = path.with_extension(format!("tmp{}-{n}", std::process::id()));
        std::fs::write(&tmp, encode(bvh, key))?;
        std::fs::rename(&tmp, &path)
    };
    if let Err(e) = write() {
        eprintln!(
            "warning: could not cache the BVH in {}: {e}",
            path.display()
        );
        return;
    }
    trim(dir, MAX_BYTES);
}

fn encode(bvh: &Bvh, key: &[u8; 32]) -> Vec<u8> {
    let nodes: &[u8] = bytemuck::cast_slice(&bvh.nodes);
    let tris: &[u8] = bytemuck::cast_slice(&bvh.tris);
    let instances: &[u8] = bytemuck::cast_slice(&bvh.instances);
    let mut sum = blake3::Hasher::new();
    sum.update(nodes);
    sum.update(tris);
    sum.update(instances);
    let mut out = Vec::with_capacity(HEADER + nodes.len() + tris.len() + instances.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT.to_le_bytes());
    for n in [
        bvh.nodes.len(),
        bvh.tris.len(),
        bvh.instances.len(),
        bvh.triangles,
    ] {
        out.extend_from_slice(&(n as u64).to_le_bytes());
    }
    out.extend_from_slice(&bvh.build_ms.to_le_bytes());
    out.extend_from_slice(key);
    out.extend_from_slice(sum.finalize().as_bytes());
    out.extend_from_slice(nodes);
    out.extend_from_slice(tris);
    out.extend_from_slice(instances);
    out
}

/// The BVH in `data`, if it is a whole file of this format for `key`.
fn decode(data: &[u8], key: &[u8; 32]) -> Result<Bvh, String> {
    if data.len() < HEADER || &data[..8] != MAGIC {
        return Err("not a multihit BVH file".into());
    }
    let u32_at = |i: usize| u32::from_le_bytes(data[i..i + 4].try_into().expect("4 bytes"));
    let u64_at = |i: usize| u64::from_le_bytes(data[i..i + 8].try_into().expect("8 bytes"));
    if u32_at(8) != FORMAT {
        return Err(format!("format {}, not {FORMAT}", u32_at(8)));
    }
    let counts = [u64_at(12), u64_at(20), u64_at(28)];
    let triangles = u64_at(36);
    let build_ms = f64::from_bits(u64_at(44));
    if &data[52..84] != key {
        return Err("made for another scene or options".into());
    }
    let sizes = [
        std::mem::size_of::<BvhNode>() as u64,
        std::mem::size_of::<BvhTri>() as u64,
        std::mem::size_of::<BvhInstance>() as u64,
    ];
    let mut at = HEADER as u64;
    let mut parts = [0..0, 0..0, 0..0];
    for k in 0..3 {
        let bytes = counts[k]
            .checked_mul(sizes[k])
            .filter(|&b| {
                at.checked_add(b)
                    .is_some_and(|end| end <= data.len() as u64)
            })
            .ok_or("shorter than its header says")?;
        parts[k] = at as usize..(at + bytes) as usize;
        at += bytes;
    }
    if at != data.len() as u64 {
        return Err("longer than its header says".into());
    }
    let mut sum = blake3::Hasher::new();
    sum.update(&data[HEADER..]);
    if sum.finalize().as_bytes() != &data[84..116] {
        return Err("its checksum does not match (a damaged file)".into());
    }
    Ok(Bvh {
        nodes: bytemuck::pod_collect_to_vec(&data[parts[0].clone()]),
        tris: bytemuck::pod_collect_to_vec(&data[parts[1].clone()]),
        instances: bytemuck::pod_collect_to_vec(&data[parts[2].clone()]),
        build_ms,
        triangles: triangles as usize,
    })
}

/// Whether `bvh` is a tree the walks and kernels can traverse for `scene`:
/// node 0 the root, each inner node's children after it and each node the
/// child of one parent (mesh trees the roots of instances), leaves of at
/// most the builders' largest (twice the leaf size, where centroids
/// coincide) in range, instances and ids within the scene.
pub fn check(bvh: &Bvh, scene: &Scene) -> Result<(), String> {
    let n = bvh.nodes.len();
    if n == 0 {
        return Err("no nodes".into());
    }
    if bvh.triangles > bvh.tris.len() {
        return Err("more triangles than references".into());
    }
    let mut parent = vec![false; n];
    for (i, node) in bvh.nodes.iter().enumerate() {
        let (first, count) = (node.first as usize, node.count);
        // The one node of a tree without triangles: no children, a box
        // that no ray meets.
        let empty = count == 0 && first == 0 && node.lo[0] > node.hi[0];
        if empty {
            continue;
        }
        if count == 0 {
            if first <= i || first + 1 >= n {
                return Err(format!("node {i}: children {first} out of order or range"));
            }
            for c in [first, first + 1] {
                if std::mem::replace(&mut parent[c], true) {
                    return Err(format!("node {c}: two parents"));
                }
            }
        } else if count == INSTANCE_LEAF {
            if first >= bvh.instances.len() {
                return Err(format!("node {i}: instance {first} out of range"));
            }
        } else if count as usize > MAX_LEAF || first + count as usize > bvh.tris.len() {
            return Err(format!("node {i}: leaf of {count} at {first} out of range"));
        }
    }
    for (k, inst) in bvh.instances.iter().enumerate() {
        if inst.root as usize >= n || inst.inst as usize >= scene.instances.len() {
            return Err(format!("instance {k}: root or scene instance out of range"));
        }
    }
    let most_geoms = scene.meshes.iter().map(|m| m.geometries.len()).max();
    let most_prims = scene
        .meshes
        .iter()
        .flat_map(|m| m.geometries.iter().map(|g| g.triangles.len()))
        .max();
    let (most_geoms, most_prims) = (most_geoms.unwrap_or(0), most_prims.unwrap_or(0));
    let keys = scene.instance_triangle_count() as u64;
    for (k, t) in bvh.tris.iter().enumerate() {
        let inst_ok = t.inst == CURRENT_INSTANCE || (t.inst as usize) < scene.instances.len();
        if !inst_ok
            || t.geom as usize >= most_geoms
            || t.prim as usize >= most_prims
            || t.key as u64 >= keys
        {
            return Err(format!("triangle {k}: ids out of range"));
        }
    }
    Ok(())
}

/// Removes the oldest `.bvh` files of `dir` until they take at most
/// `limit` bytes, and temporary files left an hour ago.
fn trim(dir: &Path, limit: u64) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut files: Vec<(std::time::SystemTime, u64, PathBuf)> = entries
        .filter_map(|e| {
            let e = e.ok()?;
            let p = e.path();
            let m = e.metadata().ok()?;
            let ext = p.extension()?.to_str()?;
            let age = m.modified().ok()?.elapsed().unwrap_or_default();
            // A writer's temporary file an hour old was left by a process
            // that died writing it.
            if ext.starts_with("tmp") && age > std::time::Duration::from_secs(3600) {
                let _ = std::fs::remove_file(&p);
            }
            if ext != "bvh" {
                return None;
            }
            Some((m.modified().ok()?, m.len(), p))
        })
        .collect();
    let mut total: u64 = files.iter().map(|f| f.1).sum();
    files.sort();
    for (_, len, path) in files {
        if total <= limit {
            break;
        }
        if std::fs::remove_file(&path).is_ok() {
            total -= len;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::builtin_scene;

    fn built(name: &str, instancing: Instancing) -> (Scene, Bvh) {
        let scene = builtin_scene(name).expect("builtin scene");
        let bvh = Bvh::build_leaves(&scene, instancing, Splits::default(), 8);
        (scene, bvh)
    }

    #[test]
    fn built_trees_pass_the_check_in_both_forms() {
        // Every built-in and stress scene (havoc has leaves past 8
        // triangles: coincident centroids), both forms.
        let stress = crate::scene::stress_names().iter();
        for name in crate::scene::builtin_names().iter().chain(stress) {
            for inst in [Instancing::Flatten, Instancing::TwoLevel] {
                let (scene, bvh) = built(name, inst);
                assert_eq!(check(&bvh, &scene), Ok(()), "{name} {inst:?}");
            }
        }
    }

    #[test]
    fn a_saved_bvh_loads_as_it_was_and_damage_or_another_key_is_refused() {
        let dir = std::env::temp_dir().join(format!("multihit-bvh-test-{}", std::process::id()));
        let (scene, bvh) = built("grid", Instancing::TwoLevel);
        let k = key(&scene, Instancing::TwoLevel, Splits::default(), 8);
        save(&dir, &k, &bvh);
        let back = load(&dir, &k, &scene).expect("loads");
        crate::bvh::tests::assert_same_records(&back, &bvh);
        assert_eq!(back.triangles, bvh.triangles);
        // Other options or scenes have other keys.
        assert_ne!(k, key(&scene, Instancing::Flatten, Splits::default(), 8));
        assert_ne!(k, key(&scene, Instancing::TwoLevel, Splits::default(), 4));
        let mut moved = scene.clone();
        moved.instances[0].transform.translation.x += 1.0;
        assert_ne!(k, key(&moved, Instancing::TwoLevel, Splits::default(), 8));
        // A flipped byte, a cut file, a file under another key.
        let data = encode(&bvh, &k);
        let mut flipped = data.clone();
        flipped[HEADER + 5] ^= 1;
        assert!(decode(&flipped, &k).err().unwrap().contains("checksum"));
        assert!(decode(&data[..data.len() - 1], &k).is_err());
        let mut huge = data.clone();
        huge[12..20].copy_from_slice(&(u64::MAX / 16).to_le_bytes());
        assert!(decode(&huge, &k).err().unwrap().contains("shorter"));
        assert!(decode(&data, &[7; 32])
            .err()
            .unwrap()
            .contains("another scene"));
        std::fs::write(file(&dir, &k), &flipped).unwrap();
        assert!(load(&dir, &k, &scene).is_none());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_check_refuses_trees_that_would_loop_or_read_out_of_range() {
        let (scene, bvh) = built("shells", Instancing::Flatten);
        let inner = bvh
            .nodes
            .iter()
            .position(|n| n.count == 0)
            .expect("an inner node");
        let leaf = bvh.nodes.iter().position(|n| n.count != 0).expect("a leaf");
        let mut cycle = bvh.clone();
        cycle.nodes[inner].first = 0;
        assert!(check(&cycle, &scene).is_err());
        // The root adopting another inner node's children: in order, but
        // a DAG (walks would count shared subtrees twice).
        let mut shared = bvh.clone();
        let other = bvh.nodes.iter().rposition(|n| n.count == 0).expect("inner");
        assert!(other > 0, "a tree with more than one inner node");
        shared.nodes[0].first = bvh.nodes[other].first;
        assert!(check(&shared, &scene)
            .err()
            .unwrap()
            .contains("two parents"));
        let mut past = bvh.clone();
        past.nodes[leaf].first = bvh.tris.len() as u32;
        assert!(check(&past, &scene).is_err());
        let mut ids = bvh.clone();
        ids.tris[0].prim = u32::MAX - 1;
        assert!(check(&ids, &scene).is_err());
        // A key past the scene's triangles would decode to no triangle.
        let mut key = bvh.clone();
        key.tris[0].key = scene.instance_triangle_count() as u32;
        assert!(check(&key, &scene).is_err());
        let mut big = bvh.clone();
        big.nodes[leaf].count = MAX_LEAF as u32 + 1;
        assert!(
            check(&big, &scene).is_err(),
            "a leaf past the builders' largest"
        );
    }

    #[test]
    fn the_folder_is_trimmed_oldest_first() {
        let dir = std::env::temp_dir().join(format!("multihit-trim-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (i, name) in ["a.bvh", "b.bvh", "c.bvh"].iter().enumerate() {
            std::fs::write(dir.join(name), vec![0u8; 100]).unwrap();
            let t =
                std::time::SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1000 + i as u64);
            std::fs::File::options()
                .write(true)
                .open(dir.join(name))
                .unwrap()
                .set_modified(t)
                .unwrap();
        }
        std::fs::write(dir.join("keep.txt"), vec![0u8; 500]).unwrap();
        let stale = dir.join("d.tmp42-0");
        std::fs::write(&stale, b"half").unwrap();
        std::fs::File::options()
            .write(true)
            .open(&stale)
            .unwrap()
            .set_modified(std::time::SystemTime::now() - std::time::Duration::from_secs(7200))
            .unwrap();
        let fresh = dir.join("e.tmp42-1");
        std::fs::write(&fresh, b"being written").unwrap();
        trim(&dir, 250);
        assert!(!stale.exists(), "a writer's file left two hours ago goes");
        assert!(fresh.exists(), "one being written stays");
        assert!(!dir.join("a.bvh").exists());
        assert!(dir.join("b.bvh").exists() && dir.join("c.bvh").exists());
        assert!(
            dir.join("keep.txt").exists(),
            "only .bvh files are the cache's"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
