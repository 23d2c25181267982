//! A bounded fuzz run of the glTF loader: thousands of deterministic
//! mutations of small valid files (bytes flipped, cut, repeated; JSON
//! numbers replaced by hostile values). Loading must return a scene or an
//! error, never panic. (A libFuzzer target would need a nightly toolchain;
//! this runs in every `cargo test`.)

use multihit::Scene;

/// splitmix64, so every run tries the same inputs.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// A .glb: two triangles with u16 indices, a points primitive, two nodes
/// (one a child with a transform) sharing the mesh.
fn glb() -> Vec<u8> {
    let pos: [[f32; 3]; 4] = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
    ];
    let idx: [u16; 6] = [0, 1, 2, 0, 2, 3];
    let mut bin: Vec<u8> = pos.iter().flatten().flat_map(|f| f.to_le_bytes()).collect();
    bin.extend(idx.iter().flat_map(|i| i.to_le_bytes()));
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],
"nodes":[{{"mesh":0,"children":[1]}},{{"mesh":0,"translation":[0,0,1],"scale":[2,2,2]}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1,"mode":4}},{{"attributes":{{"POSITION":0}},"mode":0}}]}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":4,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
{{"bufferView":1,"componentType":5123,"count":6,"type":"SCALAR"}}],
"bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":48}},{{"buffer":0,"byteOffset":48,"byteLength":12}}],
"buffers":[{{"byteLength":{}}}]}}"#,
        bin.len()
    );
    let mut json = json.into_bytes();
    while json.len() % 4 != 0 {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::new();
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((json.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&json);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(&bin);
    out
}

/// Loads `bytes`; Err only when the loader panicked.
fn survives(bytes: &[u8]) -> Result<bool, ()> {
    match std::panic::catch_unwind(|| Scene::from_gltf_slice("fuzz.glb", bytes).is_ok()) {
        Ok(ok) => Ok(ok),
        Err(_) => Err(()),
    }
}

#[test]
fn the_seed_file_loads_with_a_warning() {
    let s = Scene::from_gltf_slice("seed.glb", &glb()).expect("seed loads");
    assert_eq!(s.instances.len(), 2);
    assert_eq!(s.meshes[0].geometries.len(), 1);
    assert!(
        s.warnings.iter().any(|w| w.contains("Points")),
        "{:?}",
        s.warnings
    );
}

/// Panics anywhere in this test binary, including those the loader's own
/// safety net turns into errors: the fuzz run wants none at all.
static PANICS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

#[test]
fn mutated_files_never_panic() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        PANICS.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        previous(info);
    }));
    let seed = glb();
    let json_end = 20 + u32::from_le_bytes(seed[12..16].try_into().unwrap()) as usize;
    let mut rng = Rng(0xf022);
    let mut loaded = 0;
    let mut panics = Vec::new();
    for k in 0..3000 {
        let mut b = seed.clone();
        match k % 4 {
            // Flip bytes anywhere.
            0 => {
                for _ in 0..1 + rng.below(4) {
                    let i = rng.below(b.len());
                    b[i] ^= 1 << rng.below(8);
                }
            }
            // Cut the file short.
            1 => b.truncate(rng.below(b.len())),
            // Replace a run of digits in the JSON with a hostile number.
            2 => {
                let digits: Vec<usize> =
                    (20..json_end).filter(|&i| b[i].is_ascii_digit()).collect();
                let at = digits[rng.below(digits.len())];
                let end = (at..json_end)
                    .find(|&i| !b[i].is_ascii_digit())
                    .unwrap_or(json_end);
                let hostile = [
                    "0",
                    "1",
                    "4294967295",
                    "65535",
                    "7",
                    "100000000",
                    "3",
                    "2",
                    "12",
                    "48",
                ];
                let v = hostile[rng.below(hostile.len())].as_bytes();
                // Keep the JSON chunk's length: pad or cut with spaces.
                let mut s = v.to_vec();
                s.resize(end - at, b' ');
                if v.len() <= end - at {
                    b[at..end].copy_from_slice(&s);
                } else {
                    b.splice(at..end, v.iter().copied());
                }
            }
            // Repeat a slice of the binary chunk over another.
            _ => {
                let (a, c) = (rng.below(b.len()), rng.below(b.len()));
                let n = rng.below(16).min(b.len() - a.max(c));
                let src = b[a..a + n].to_vec();
                b[c..c + n].copy_from_slice(&src);
            }
        }
        match survives(&b) {
            Ok(true) => loaded += 1,
            Ok(false) => {}
            Err(()) => panics.push(k),
        }
    }
    assert!(
        panics.is_empty(),
        "the loader panicked on mutations {panics:?}"
    );
    let caught = PANICS.load(std::sync::atomic::Ordering::SeqCst);
    assert_eq!(
        caught, 0,
        "{caught} panics inside the loader (turned into errors)"
    );
    // The run exercised both outcomes.
    assert!(loaded > 50 && loaded < 2950, "{loaded} of 3000 loaded");
}

#[test]
fn corpus_of_known_bad_files_is_rejected_cleanly() {
    let seed = glb();
    let json_len = u32::from_le_bytes(seed[12..16].try_into().unwrap()) as usize;
    let json = String::from_utf8(seed[20..20 + json_len].to_vec()).unwrap();
    let with_json = |j: &str| {
        let mut j = j.as_bytes().to_vec();
        while j.len() % 4 != 0 {
            j.push(b' ');
        }
        let mut out = seed[..12].to_vec();
        out.extend((j.len() as u32).to_le_bytes());
        out.extend(b"JSON");
        out.extend(&j);
        out.extend(&seed[20 + json_len..]);
        let total = out.len() as u32;
        out[8..12].copy_from_slice(&total.to_le_bytes());
        out
    };
    let cases: &[(&str, Vec<u8>, &str)] = &[
        ("truncated", seed[..seed.len() - 20].to_vec(), "malformed"),
        (
            "index out of range",
            {
                let mut b = seed.clone();
                let at = b.len() - 12; // first index
                b[at] = 200;
                b
            },
            "uses vertex 200",
        ),
        (
            "view past its buffer",
            with_json(&json.replace(
                r#""byteOffset":48,"byteLength":12"#,
                r#""byteOffset":48,"byteLength":9999"#,
            )),
            "past its buffer",
        ),
        (
            "accessor past its view",
            with_json(&json.replace(r#""count":6"#, r#""count":600"#)),
            "need",
        ),
        (
            "external buffer",
            with_json(&json.replace(
                r#""buffers":[{"byteLength""#,
                r#""buffers":[{"uri":"missing.bin","byteLength""#,
            )),
            "external",
        ),
        (
            "only points",
            with_json(&json.replace(r#""mode":4"#, r#""mode":1"#)),
            "no triangles",
        ),
    ];
    for (what, bytes, needle) in cases {
        match survives(bytes) {
            Err(()) => panic!("{what}: panicked"),
            Ok(true) => panic!("{what}: loaded"),
            Ok(false) => {
                let e = Scene::from_gltf_slice("bad.glb", bytes)
                    .unwrap_err()
                    .to_string();
                assert!(
                    e.to_lowercase().contains(&needle.to_lowercase()),
                    "{what}: {needle:?} not in {e:?}"
                );
            }
        }
    }
}
