//! Seeded mutations for the readers' fuzz tests (stable `cargo test`): blind
//! byte damage, JSON edits that keep the document parseable, OBJ edits
//! that keep it line-structured, and PNG chunk edits re-sealed with a fresh
//! CRC so the decoder's checks past the CRC see hostile input too.

use fvv_core::rng::Rng;
use serde_json::{Value, json};

/// Blind damage: flips, overwrites, truncation, extension, a repeated or
/// removed slice.
pub fn bytes(rng: &mut Rng, src: &[u8]) -> Vec<u8> {
    let mut b = src.to_vec();
    let n = b.len().max(1);
    match rng.below(6) {
        0 => {
            for _ in 0..1 + rng.below(8) {
                let i = rng.below(n);
                if let Some(x) = b.get_mut(i) {
                    *x ^= 1 << rng.below(8);
                }
            }
        }
        1 => {
            let i = rng.below(n);
            for k in 0..1 + rng.below(16) {
                if let Some(x) = b.get_mut(i + k) {
                    *x = rng.next_u64() as u8;
                }
            }
        }
        2 => b.truncate(rng.below(n)),
        3 => b.extend((0..1 + rng.below(64)).map(|_| rng.next_u64() as u8)),
        4 => {
            let (i, len) = (rng.below(n), 1 + rng.below(64));
            let piece: Vec<u8> = b.iter().skip(i).take(len).copied().collect();
            let at = rng.below(n).min(b.len());
            b.splice(at..at, piece);
        }
        _ => {
            let (i, len) = (rng.below(n).min(b.len()), rng.below(64));
            let end = (i + len).min(b.len());
            b.drain(i..end);
        }
    }
    b
}

/// Values that sit on the edges validators get wrong.
pub fn interesting(rng: &mut Rng) -> Value {
    let choices = [
        json!(0),
        json!(1),
        json!(-1),
        json!(2),
        json!(255),
        json!(256),
        json!(65535),
        json!(16385),
        json!(4_294_967_295u64),
        json!(4_294_967_296u64),
        json!(u64::MAX),
        json!(i64::MIN),
        json!(1e308),
        json!(-1e308),
        json!(1e-320),
        json!(0.5),
        json!(""),
        json!("{frame:04}"),
        json!("{camera}"),
        json!("../../etc/passwd"),
        json!("/dev/zero"),
        json!("{frame:99999}"),
        json!(null),
        json!(true),
        json!([]),
        json!({}),
        json!([[0.0, 0.0, 0.0, 0.0]; 4].to_vec()),
        json!([[1e308, 1e308, 1e308, 1e308]; 4].to_vec()),
    ];
    choices[rng.below(choices.len())].clone()
}

/// Paths to every node of `v` (`/`-separated, as `Value::pointer` reads).
fn nodes(v: &Value, path: &str, out: &mut Vec<String>) {
    out.push(path.to_string());
    match v {
        Value::Object(m) => {
            for (k, c) in m {
                nodes(c, &format!("{path}/{k}"), out);
            }
        }
        Value::Array(a) => {
            for (i, c) in a.iter().enumerate() {
                nodes(c, &format!("{path}/{i}"), out);
            }
        }
        _ => {}
    }
}

/// A structural edit: a node replaced by an edge value, removed, or
/// duplicated into an array; then serialised.
pub fn json(rng: &mut Rng, src: &Value) -> Vec<u8> {
    let mut v = src.clone();
    for _ in 0..1 + rng.below(3) {
        let mut all = Vec::new();
        nodes(&v, "", &mut all);
        let path = all[rng.below(all.len())].clone();
        let Some((parent, key)) = path.rsplit_once('/') else {
            continue;
        };
        let value = v.pointer(&path).cloned().unwrap_or(Value::Null);
        let Some(p) = v.pointer_mut(parent) else {
            continue;
        };
        match (rng.below(3), p) {
            (0, Value::Object(m)) => {
                m.remove(key);
            }
            (1, Value::Array(a)) => {
                let i = key.parse::<usize>().unwrap_or(0).min(a.len());
                a.insert(i, value);
            }
            (_, Value::Object(m)) => {
                m.insert(key.to_string(), interesting(rng));
            }
            (_, Value::Array(a)) => {
                if let Some(x) = key.parse::<usize>().ok().and_then(|i| a.get_mut(i)) {
                    *x = interesting(rng);
                }
            }
            _ => {}
        }
    }
    serde_json::to_vec_pretty(&v).expect("a JSON value serialises")
}

/// Tokens that break OBJ readers.
const OBJ_TOKENS: [&str; 16] = [
    "0",
    "-1",
    "-999999",
    "1",
    "2147483648",
    "99999999999",
    "nan",
    "inf",
    "-inf",
    "1e39",
    "0/0",
    "1//1",
    "1/1/1/1",
    "",
    "v",
    "f",
];

/// An edit of an OBJ's text: a token replaced, a line removed, repeated or
/// cut short.
pub fn obj(rng: &mut Rng, src: &str) -> String {
    let mut lines: Vec<String> = src.lines().map(str::to_string).collect();
    if lines.is_empty() {
        return String::new();
    }
    for _ in 0..1 + rng.below(3) {
        let i = rng.below(lines.len());
        match rng.below(4) {
            0 => {
                let mut toks: Vec<String> = lines[i].split(' ').map(str::to_string).collect();
                let k = rng.below(toks.len());
                toks[k] = OBJ_TOKENS[rng.below(OBJ_TOKENS.len())].to_string();
                lines[i] = toks.join(" ");
            }
            1 => {
                lines.remove(i);
                if lines.is_empty() {
                    break;
                }
            }
            2 => {
                let l = lines[i].clone();
                lines.insert(rng.below(lines.len()), l);
            }
            _ => {
                let cut = rng.below(lines[i].len() + 1);
                lines[i].truncate(cut);
            }
        }
    }
    lines.join("\n")
}

/// The chunks of a PNG: (offset of the length field, data length).
fn png_chunks(b: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut at = 8;
    while at + 12 <= b.len() {
        let len = u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]) as usize;
        if at + 12 + len > b.len() {
            break;
        }
        out.push((at, len));
        at += 12 + len;
    }
    out
}

/// Recomputes the CRC of the chunk at `at` with `len` data bytes.
pub fn seal_png_chunk(b: &mut [u8], at: usize, len: usize) {
    let crc = crc32fast::hash(&b[at + 4..at + 8 + len]);
    b[at + 8 + len..at + 12 + len].copy_from_slice(&crc.to_be_bytes());
}

/// A PNG with the header's fields (size, depth, colour type, interlace)
/// or one chunk's data damaged, its CRC made right again.
pub fn png(rng: &mut Rng, src: &[u8]) -> Vec<u8> {
    let mut b = src.to_vec();
    let chunks = png_chunks(&b);
    if chunks.is_empty() {
        return bytes(rng, src);
    }
    let (at, len) = if rng.below(2) == 0 {
        chunks[0] // IHDR
    } else {
        chunks[rng.below(chunks.len())]
    };
    let data = at + 8;
    if len == 0 {
        return b;
    }
    if at == chunks[0].0 && len == 13 && rng.below(2) == 0 {
        // Width, height, bit depth, colour type, interlace.
        let sizes = [
            0u32,
            1,
            7,
            16384,
            16385,
            65535,
            1 << 20,
            u32::MAX >> 1,
            u32::MAX,
        ];
        match rng.below(4) {
            0 => b[data..data + 4].copy_from_slice(&sizes[rng.below(sizes.len())].to_be_bytes()),
            1 => {
                b[data + 4..data + 8].copy_from_slice(&sizes[rng.below(sizes.len())].to_be_bytes())
            }
            2 => b[data + 8] = [1u8, 2, 4, 8, 16, 3][rng.below(6)],
            _ => b[data + 9 + rng.below(4)] = rng.next_u64() as u8,
        }
    } else {
        for _ in 0..1 + rng.below(4) {
            let i = data + rng.below(len);
            b[i] ^= 1 << rng.below(8);
        }
    }
    seal_png_chunk(&mut b, at, len);
    b
}
