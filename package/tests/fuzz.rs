//! Mutation fuzzing on stable: thousands of damaged copies of a valid
//! package, each opened and, when it opens, read and decoded in full
//! (`Package::verify`). The reader must never panic, and must either refuse
//! the file with an error or return a package whose every chunk decodes.
//!
//! Blind mutations (bit flips, overwrites, truncation, extension, garbage)
//! mostly stop at the footer or a CRC; the structure-aware ones re-seal
//! the file afterwards (manifest edits with a fresh CRC, chunk damage with
//! the chunk's CRC updated), so the manifest validator, the KTX2 parser and
//! the codecs see hostile input too. `package/fuzz/` runs the same check
//! under libFuzzer for longer runs.

mod common;

use std::collections::BTreeMap;
use std::io::Cursor;
use std::panic::{AssertUnwindSafe, catch_unwind};

use common::*;
use fvv_package::{Package, PackageError, crc32};
use serde_json::{Value, json};

/// Seeded SplitMix64: the same cases on every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }

    fn byte(&mut self) -> u8 {
        self.next() as u8
    }
}

/// Values that sit on the edges validators get wrong.
fn interesting(rng: &mut Rng) -> Value {
    let choices = [
        json!(0),
        json!(1),
        json!(-1),
        json!(2),
        json!(3),
        json!(5),
        json!(16),
        json!(255),
        json!(256),
        json!(2047),
        json!(2048),
        json!(2049),
        json!(65535),
        json!(u32::MAX),
        json!(u64::from(u32::MAX) + 1),
        json!(i64::MAX),
        json!(u64::MAX),
        json!(u64::MAX - 15),
        json!(1e300),
        json!(-1e300),
        json!(0.5),
        json!(1e-40),
        json!(null),
        json!(""),
        json!("bc7_srgb"),
        json!("r8_uint"),
        json!("mesh"),
        json!([]),
        json!({}),
    ];
    choices[rng.below(choices.len())].clone()
}

/// The JSON pointer of every leaf of a value.
fn leaves(v: &Value, path: &str, out: &mut Vec<String>) {
    match v {
        Value::Object(map) => {
            for (k, child) in map {
                let key = k.replace('~', "~0").replace('/', "~1");
                leaves(child, &format!("{path}/{key}"), out);
            }
        }
        Value::Array(items) => {
            for (i, child) in items.iter().enumerate() {
                leaves(child, &format!("{path}/{i}"), out);
            }
        }
        _ => out.push(path.to_string()),
    }
}

/// Rewrites the manifest: an edge value, a small offset shift, a removed
/// or duplicated chunk entry.
fn mutate_manifest(rng: &mut Rng, file: &[u8], json: &Value) -> Vec<u8> {
    let mut v = json.clone();
    for _ in 0..1 + rng.below(3) {
        let mut paths = Vec::new();
        leaves(&v, "", &mut paths);
        let path = paths
            .get(rng.below(paths.len()))
            .cloned()
            .unwrap_or_default();
        match rng.below(6) {
            0..=2 => {
                let value = interesting(rng);
                if let Some(slot) = v.pointer_mut(&path) {
                    *slot = value;
                }
            }
            3 => {
                let shift = rng.below(33) as i64 - 16;
                if let Some(slot) = v.pointer_mut(&path)
                    && let Some(n) = slot.as_i64()
                {
                    *slot = json!(n.saturating_add(shift));
                }
            }
            4 => {
                if let Some(chunks) = v["chunks"].as_array_mut()
                    && !chunks.is_empty()
                {
                    let i = rng.below(chunks.len());
                    chunks.remove(i);
                }
            }
            _ => {
                if let Some(chunks) = v["chunks"].as_array_mut()
                    && !chunks.is_empty()
                {
                    let i = rng.below(chunks.len());
                    let c = chunks[i].clone();
                    chunks.push(c);
                }
            }
        }
    }
    with_manifest_bytes(file, &serde_json::to_vec(&v).unwrap_or_default())
}

/// Damages one chunk's bytes and writes the matching CRC into the manifest,
/// so the damage reaches the KTX2 parser or a codec.
fn mutate_chunk_sealed(rng: &mut Rng, file: &[u8], json: &Value) -> Vec<u8> {
    let mut v = json.clone();
    let Some(n) = v["chunks"].as_array().map(Vec::len) else {
        return file.to_vec();
    };
    let i = rng.below(n);
    let off = v["chunks"][i]["offset"].as_u64().unwrap_or(0) as usize;
    let size = v["chunks"][i]["size"].as_u64().unwrap_or(0) as usize;
    let mut out = file.to_vec();
    // KTX2 headers and level indices live in the first ~200 bytes.
    let span = size.clamp(1, 200);
    for _ in 0..1 + rng.below(4) {
        let at = off + rng.below(span);
        if let Some(b) = out.get_mut(at) {
            *b = match rng.below(4) {
                0 => *b ^ (1 << rng.below(8)),
                1 => 0,
                2 => 0xFF,
                _ => rng.byte(),
            };
        }
    }
    let crc = out.get(off..off + size).map(crc32).unwrap_or(0);
    v["chunks"][i]["crc32"] = json!(crc);
    with_manifest_bytes(&out, &serde_json::to_vec(&v).unwrap_or_default())
}

fn mutate(rng: &mut Rng, strategy: usize, file: &[u8], json: &Value) -> Vec<u8> {
    let mut f = file.to_vec();
    match strategy {
        // Bit flips.
        0 => {
            for _ in 0..1 + rng.below(8) {
                let at = rng.below(f.len());
                f[at] ^= 1 << rng.below(8);
            }
        }
        // Overwrite a run of bytes.
        1 => {
            let at = rng.below(f.len());
            let fill = [0x00, 0xFF, 0x7F, 0x80, rng.byte()][rng.below(5)];
            for b in f.iter_mut().skip(at).take(1 + rng.below(16)) {
                *b = fill;
            }
        }
        // Truncate.
        2 => f.truncate(rng.below(f.len())),
        // Extend with garbage.
        3 => {
            for _ in 0..1 + rng.below(64) {
                f.push(rng.byte());
            }
        }
        // Insert or delete in the middle (shifts everything after).
        4 => {
            let at = rng.below(f.len());
            if rng.below(2) == 0 {
                f.insert(at, rng.byte());
            } else {
                f.remove(at);
            }
        }
        // Random garbage, sometimes behind a valid header.
        5 => {
            let len = rng.below(4096);
            f = (0..len).map(|_| rng.byte()).collect();
            if rng.below(2) == 0 {
                let keep = file.len().min(16).min(f.len());
                f[..keep].copy_from_slice(&file[..keep]);
            }
        }
        // Re-sealed manifest edits.
        6..=8 => f = mutate_manifest(rng, file, json),
        // Re-sealed chunk damage.
        _ => f = mutate_chunk_sealed(rng, file, json),
    }
    f
}

const STRATEGIES: [&str; 10] = [
    "bit flips",
    "overwrite",
    "truncate",
    "extend",
    "insert/delete",
    "garbage",
    "manifest edit",
    "manifest edit",
    "manifest edit",
    "sealed chunk damage",
];

/// Opens and fully reads `bytes`; `Ok` only when every chunk decodes.
fn check(bytes: Vec<u8>) -> Result<(), String> {
    let mut pkg = Package::from_reader(Cursor::new(bytes)).map_err(|e| variant(&e))?;
    pkg.verify().map(|_| ()).map_err(|e| variant(&e))
}

/// The error's variant name, to tally outcomes.
fn variant(e: &PackageError) -> String {
    let debug = format!("{e:?}");
    let name = debug.split([' ', '{', '(']).next().unwrap_or(&debug);
    // KTX2 errors are one variant; keep the first words of their message.
    if let PackageError::Ktx2(msg) = e {
        let words: Vec<&str> = msg
            .split_whitespace()
            .filter(|w| !w.contains(|c: char| c.is_ascii_digit()))
            .take(3)
            .collect();
        format!("{name}: {}", words.join(" "))
    } else {
        name.to_string()
    }
}

/// What [`fuzz`] saw: per (strategy, error variant) the count, and per
/// strategy how many inputs were accepted and rejected.
struct Tally {
    outcomes: BTreeMap<(&'static str, String), usize>,
    accepted: [usize; STRATEGIES.len()],
    rejected: [usize; STRATEGIES.len()],
}

/// Mutates `file` `cases` times, opening and verifying each result; panics
/// (saving the input) if one makes the reader panic.
fn fuzz(name: &str, file: &[u8], cases: usize, seed: u64) -> Tally {
    let json = manifest_json(file);
    check(file.to_vec()).expect("the unmutated package is valid");
    // Seed for the cargo-fuzz corpus (see package/fuzz/).
    if let Some(dir) = std::env::var_os("FVV_FUZZ_SEED_DIR") {
        let dir = std::path::PathBuf::from(dir);
        std::fs::create_dir_all(&dir).expect("seed folder");
        std::fs::write(dir.join(format!("{name}.fvvpkg")), file).expect("seed written");
    }
    let mut rng = Rng(seed);
    let mut t = Tally {
        outcomes: BTreeMap::new(),
        accepted: [0; STRATEGIES.len()],
        rejected: [0; STRATEGIES.len()],
    };
    for case in 0..cases {
        let strategy = rng.below(STRATEGIES.len());
        let bytes = mutate(&mut rng, strategy, file, &json);
        let result = catch_unwind(AssertUnwindSafe(|| check(bytes.clone())));
        let Ok(result) = result else {
            let path = std::env::temp_dir().join(format!("fvv-package-fuzz-{name}-{case}.bin"));
            let _ = std::fs::write(&path, &bytes);
            panic!(
                "{name} case {case} ({}) panicked; input saved to {}",
                STRATEGIES[strategy],
                path.display()
            );
        };
        match result {
            Ok(()) => t.accepted[strategy] += 1,
            Err(label) => {
                t.rejected[strategy] += 1;
                *t.outcomes.entry((STRATEGIES[strategy], label)).or_default() += 1;
            }
        }
    }
    eprintln!("{name}: {cases} mutated packages opened and verified");
    for (i, s) in STRATEGIES.iter().enumerate() {
        eprintln!(
            "  {s:>20}: {} accepted, {} rejected",
            t.accepted[i], t.rejected[i]
        );
    }
    for ((strategy, label), n) in &t.outcomes {
        eprintln!("  {strategy:>20} -> {n:>6} × {label}");
    }
    t
}

#[test]
fn mutated_packages_never_panic() {
    let t = fuzz("sample", &sample_package(), 30_000, 0x5EED_F00D_CAFE_0001);
    // Not vacuous: the structure-aware mutations get past the CRCs and
    // reach the validator and the decoders, and some damage is harmless
    // (e.g. an edit to a skipped entry's reason or a level's pixel bytes).
    let distinct: std::collections::BTreeSet<&String> = t.outcomes.keys().map(|(_, l)| l).collect();
    assert!(
        distinct.len() >= 20,
        "only {} kinds of rejection: {distinct:?}",
        distinct.len()
    );
    assert!(
        t.accepted[9] > 0 && t.rejected[9] > 0,
        "sealed chunk damage: {} / {}",
        t.accepted[9],
        t.rejected[9]
    );
    assert!(t.accepted[6] + t.accepted[7] + t.accepted[8] > 0);
    assert_eq!(t.accepted[5], 0, "random garbage opened as a package");
}

/// The same on a package of the current version, whose predicted
/// positions, vertex sources and deflated camera maps the version-1
/// sample lacks.
#[test]
fn mutated_version_2_packages_never_panic() {
    let t = fuzz(
        "sample-v2",
        &sample_package_v2(),
        20_000,
        0x5EED_F00D_CAFE_0002,
    );
    let reached = |variant: &str| t.outcomes.keys().any(|(_, l)| l == variant);
    for variant in ["Positions", "VertexSources", "CameraMap"] {
        assert!(
            reached(variant),
            "no mutation reached the {variant} decoder"
        );
    }
    assert!(t.accepted[9] > 0 && t.rejected[9] > 0);
    assert_eq!(t.accepted[5], 0, "random garbage opened as a package");
}
