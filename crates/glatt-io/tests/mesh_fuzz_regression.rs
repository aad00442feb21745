//! Deterministic mutation testing of the mesh loaders (a plain-Rust companion of the cargo-fuzz
//! targets in `fuzz/`), plus the inputs cargo-fuzz found, kept as regression cases.
//!
//! Every mutated file must either load (and then validate or fail with an error, and assemble
//! its operators) or fail with an error: never panic. A panic hook counts panics, including those
//! that `parse_gltf` catches from the third-party `gltf` crate.

use glatt_core::{Discretization, Energy};
use glatt_io::mesh::{parse_gltf, parse_obj, parse_off, LoadedMesh, MeshIoError};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

static PANICS: AtomicUsize = AtomicUsize::new(0);

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn read(rel: &str) -> Vec<u8> {
    std::fs::read(root().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 17
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const TOKENS: [&[u8]; 12] = [
    b"-1",
    b"0",
    b"nan",
    b"inf",
    b"1e308",
    b"99999999999999999999",
    b"4294967295",
    b"\n",
    b" ",
    b"/",
    b"#",
    b"3",
];

fn mutate(input: &[u8], rng: &mut Lcg) -> Vec<u8> {
    let mut d = input.to_vec();
    for _ in 0..1 + rng.below(4) {
        if d.is_empty() {
            d.push(b'0');
        }
        let at = rng.below(d.len());
        match rng.below(6) {
            0 => d[at] = rng.next() as u8,
            1 => d.truncate(at),
            2 => {
                d.remove(at);
            }
            3 => {
                let t = TOKENS[rng.below(TOKENS.len())];
                d.splice(at..at, t.iter().copied());
            }
            4 => {
                let end = (at + 1 + rng.below(64)).min(d.len());
                let chunk: Vec<u8> = d[at..end].to_vec();
                let to = rng.below(d.len());
                d.splice(to..to, chunk);
            }
            _ => {
                // Overwrite a little-endian u32 (binary formats: counts, offsets, lengths).
                if at + 4 <= d.len() {
                    let v = [0u32, 1, 0xffff_ffff, 0x7fff_ffff, 12, 1 << 20][rng.below(6)];
                    d[at..at + 4].copy_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    d
}

fn exercise(r: Result<LoadedMesh, MeshIoError>) {
    let Ok(loaded) = r else { return };
    let Ok(mesh) = loaded.to_trimesh() else { return };
    if mesh.num_faces() > 5000 {
        return;
    }
    for e in Energy::ALL {
        let q = mesh.energy_matrix(e).expect("a validated mesh assembles");
        assert!(q.values().iter().all(|v| v.is_finite()), "non-finite entries in {e}");
    }
    assert!(mesh.mass_diagonal().iter().all(|&m| m > 0.0 && m.is_finite()));
}

/// Inputs found by `cargo fuzz` (see `fuzz/README.md`); each once crashed or misbehaved.
fn regressions() -> Vec<(&'static str, Vec<u8>)> {
    let mut v: Vec<(&'static str, Vec<u8>)> = Vec::new();
    let dir = root().join("fuzz/regressions");
    let entries = std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    {
        let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for p in paths {
            let name = p.file_name().and_then(|s| s.to_str()).unwrap_or("").to_string();
            let kind = if name.starts_with("obj") {
                "obj"
            } else if name.starts_with("off") {
                "off"
            } else {
                "glb"
            };
            v.push((kind, std::fs::read(&p).expect("regression file")));
        }
    }
    assert!(!v.is_empty(), "no regression inputs in {}", dir.display());
    v
}

fn run(kind: &str, data: &[u8]) {
    match kind {
        "obj" => exercise(parse_obj(data, "m.obj")),
        "off" => exercise(parse_off(data, "m.off")),
        _ => exercise(parse_gltf(data, "m.glb", None)),
    }
}

#[test]
fn mutated_files_never_panic() {
    std::panic::set_hook(Box::new(|info| {
        PANICS.fetch_add(1, Ordering::SeqCst);
        eprintln!("panic: {info}");
    }));
    let inputs: Vec<(&str, Vec<u8>)> = vec![
        ("off", read("assets/meshes/planexy.off")),
        ("off", read("assets/meshes/grid.off")),
        ("off", read("fuzz/seeds/off/coff.off")),
        ("obj", read("fuzz/seeds/obj/quad.obj")),
        ("obj", read("assets/meshes/snail.obj")[..4000].to_vec()),
        ("glb", read("fuzz/seeds/glb/square-u16.glb")),
        ("glb", read("fuzz/seeds/glb/strip-u8.glb")),
        ("glb", read("fuzz/seeds/glb/hierarchy-u32.glb")),
        ("glb", read("fuzz/seeds/glb/square-embedded.gltf")),
    ];
    let mut rng = Lcg(20180801);
    for (kind, data) in &inputs {
        run(kind, data);
        for _ in 0..1500 {
            let m = mutate(data, &mut rng);
            run(kind, &m);
        }
    }
    for (kind, data) in regressions() {
        run(kind, &data);
    }
    let _ = std::panic::take_hook();
    assert_eq!(PANICS.load(Ordering::SeqCst), 0, "a loader panicked (see stderr)");
}
