//! The container end to end: round trips through memory and files, the
//! atomic write, streaming reads, and one test per malformed input.

mod common;

use std::io::{Cursor, Read, Seek, SeekFrom};
use std::sync::{Arc, Mutex};

use common::*;
use fvv_package::container::{MAX_MANIFEST_BYTES, partial_path};
use fvv_package::{ChunkKind, Package, PackageError, PackageFile, TextureFormat};
use glam::Vec3;
use serde_json::json;

fn open(bytes: Vec<u8>) -> Result<Package<Cursor<Vec<u8>>>, PackageError> {
    Package::from_reader(Cursor::new(bytes))
}

fn open_err(bytes: Vec<u8>) -> PackageError {
    match open(bytes) {
        Ok(_) => panic!("expected the reader to refuse the file"),
        Err(e) => e,
    }
}

#[test]
fn round_trip_in_memory() {
    let file = sample_package();
    let mut pkg = open(file).expect("valid package");
    let m = pkg.manifest().clone();
    // Readers read every older version.
    assert_eq!(m.format_version, 1);
    // mesh + material + detail + 2 frames × (positions + normals + 2 × (layer + camera map)).
    assert_eq!(m.chunks.len(), 3 + 2 * (2 + 2 * 2));
    let mut expected = manifest();
    expected.format_version = m.format_version;
    expected.chunks = m.chunks.clone();
    assert_eq!(m, expected);
    assert!(m.chunks.iter().all(|c| c.offset % 16 == 0));

    let mesh = pkg.read_mesh().expect("mesh");
    assert_eq!(mesh.indices, indices());
    assert_eq!(mesh.uvs, uvs());
    let b = bounds();
    for f in 0..FRAMES {
        let p = pkg.read_positions(f).expect("positions");
        for (got, want) in p.iter().zip(positions(f)) {
            assert!((*got - want).abs().cmple(b.max_error() + 1e-6).all());
        }
        let n = pkg.read_normals(f).expect("normals");
        for (got, want) in n.iter().zip(normals(f)) {
            let deg = got.cross(want).length().atan2(got.dot(want)).to_degrees();
            assert!(deg <= fvv_package::codec::normals::MAX_ANGLE_ERROR_DEG);
        }
        for l in 0..LAYERS {
            let i = pkg
                .lookup(ChunkKind::LayerTexture, f, Some(l))
                .expect("layer");
            let t = pkg.read_texture(i).expect("texture");
            assert_eq!(
                (t.format, t.width, t.height, t.level_count()),
                (TextureFormat::Rgba8Srgb, 8, 8, 4)
            );
            let want = levels(TextureFormat::Rgba8Srgb, 8, 8, 4, (10 * f + l) as u8);
            for (p, w) in want.iter().enumerate() {
                assert_eq!(t.level(p), Some(w.as_slice()));
            }
            assert_eq!(t.level(4), None);
        }
    }
    // The shared material map is what every frame looks up.
    let shared = pkg
        .find(ChunkKind::MaterialMap, None, None)
        .expect("material map");
    assert_eq!(pkg.lookup(ChunkKind::MaterialMap, 1, None), Some(shared));
    let report = pkg.verify().expect("every chunk decodes");
    assert_eq!(report.chunks, m.chunks.len());
    assert_eq!(report.bytes, m.chunks.iter().map(|c| c.size).sum::<u64>());
}

#[test]
fn file_write_is_atomic() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("take.fvvpkg");
    let mut out = PackageFile::create(&path).expect("create");
    let partial = partial_path(&path);
    assert_eq!(
        partial.file_name().and_then(|n| n.to_str()),
        Some("take.fvvpkg.partial")
    );
    for (k, f, b) in geometry_v2() {
        out.add_chunk(k, f, &b).expect("geometry");
    }
    // Until finished only the partial file exists.
    assert!(partial.exists());
    assert!(!path.exists());
    let mut m = manifest_v2();
    m.modes.layered = false;
    m.modes.relit = false;
    // A manifest the reader would refuse is refused before anything is renamed.
    let err = out.finish(m).expect_err("no mode");
    assert!(
        matches!(err, PackageError::InvalidField { ref field, .. } if field == "modes"),
        "{err}"
    );
    assert!(!path.exists());
    assert!(
        !partial.exists(),
        "a failed export removes its partial file"
    );

    // Again, completely.
    let mut out = PackageFile::create(&path).expect("create");
    for (k, f, b) in geometry_v2() {
        out.add_chunk(k, f, &b).expect("geometry");
    }
    let mut m = manifest_v2();
    m.modes.layered = false;
    m.modes.relit = true;
    m.materials.truncate(1);
    // Relit needs a material map (normals come from the positions).
    out.add_texture(
        ChunkKind::MaterialMap,
        None,
        None,
        &ktx2(TextureFormat::R8Uint, 8, 8, 4, 0),
    )
    .expect("materials");
    let written = out.finish(m).expect("complete");
    assert_eq!(written, path);
    assert!(path.exists());
    assert!(!partial.exists());
    let mut pkg = Package::open(&path).expect("opens");
    assert_eq!(pkg.manifest().chunks.len(), 2 + 2 + 1);
    pkg.verify().expect("verifies");
}

#[test]
fn dropped_export_leaves_nothing() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("cancelled.fvvpkg");
    {
        let mut out = PackageFile::create(&path).expect("create");
        out.add_chunk(ChunkKind::Mesh, None, &[0; 64])
            .expect("chunk");
    }
    assert!(!path.exists());
    assert!(!partial_path(&path).exists());
}

#[test]
fn unfinished_bytes_are_incomplete() {
    // What a killed exporter leaves in `<path>.partial`: header and chunks,
    // no manifest, no footer.
    let file = sample_package();
    let (manifest_off, _) = manifest_range(&file);
    let err = open_err(file[..manifest_off].to_vec());
    assert!(matches!(err, PackageError::Incomplete { .. }), "{err}");
    assert!(err.to_string().contains("incomplete"));

    // A complete file cut anywhere past the header is incomplete too.
    for cut in [48, 100, file.len() / 2, file.len() - 33, file.len() - 1] {
        let err = open_err(file[..cut].to_vec());
        assert!(
            matches!(err, PackageError::Incomplete { .. }),
            "cut {cut}: {err}"
        );
    }
    let err = open_err(file[..20].to_vec());
    assert!(
        matches!(err, PackageError::TooShort { len: 20, min: 48 }),
        "{err}"
    );
}

/// Records which bytes of the source were read.
struct Spy {
    inner: Cursor<Vec<u8>>,
    reads: Arc<Mutex<Vec<(u64, u64)>>>,
}

impl Read for Spy {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let at = self.inner.position();
        let n = self.inner.read(buf)?;
        self.reads.lock().expect("lock").push((at, at + n as u64));
        Ok(n)
    }
}

impl Seek for Spy {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

#[test]
fn reading_a_frame_reads_only_that_frame() {
    let file = sample_package();
    let (manifest_off, _) = manifest_range(&file);
    let reads = Arc::new(Mutex::new(Vec::new()));
    let mut pkg = Package::from_reader(Spy {
        inner: Cursor::new(file),
        reads: reads.clone(),
    })
    .expect("valid");
    // Opening reads the header, the footer and the manifest, no chunk.
    for &(a, b) in reads.lock().expect("lock").iter() {
        assert!(b <= 16 || a >= manifest_off as u64, "open read {a}..{b}");
    }
    reads.lock().expect("lock").clear();
    pkg.read_positions(1).expect("positions");
    let chunk = pkg.manifest().chunks[pkg
        .find(ChunkKind::Positions, Some(1), None)
        .expect("chunk")]
    .clone();
    let r = reads.lock().expect("lock").clone();
    assert!(!r.is_empty());
    for (a, b) in r {
        assert!(
            a >= chunk.offset && b <= chunk.offset + chunk.size,
            "read {a}..{b}"
        );
    }
    let frame1: Vec<usize> = pkg.frame_chunks(1).collect();
    assert_eq!(frame1.len(), 2 + 2 * 2);
    assert!(
        frame1
            .iter()
            .all(|&i| pkg.manifest().chunks[i].frame == Some(1))
    );
}

#[test]
fn header_errors() {
    let file = sample_package();

    let mut f = file.clone();
    f[0] = b'P';
    let err = open_err(f);
    assert!(
        matches!(err, PackageError::BadMagic { found, .. } if found[0] == b'P'),
        "{err}"
    );

    let mut f = file.clone();
    f[8..12].copy_from_slice(&3u32.to_le_bytes());
    let err = open_err(f);
    assert!(
        matches!(
            err,
            PackageError::UnsupportedVersion {
                found: 3,
                supported: 2
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("update the player"));

    let mut f = file.clone();
    f[8..12].copy_from_slice(&0u32.to_le_bytes());
    assert!(matches!(
        open_err(f),
        PackageError::UnsupportedVersion { found: 0, .. }
    ));

    let mut f = file.clone();
    f[12] = 1;
    assert!(matches!(open_err(f), PackageError::ReservedFlags(1)));
}

#[test]
fn footer_errors() {
    let file = sample_package();
    let n = file.len();
    let (off, len) = manifest_range(&file);

    let mut f = file.clone();
    f[n - 1] ^= 0xFF;
    assert!(matches!(open_err(f), PackageError::Incomplete { .. }));

    let mut f = file.clone();
    f[n - 12] = 1; // reserved word
    assert!(matches!(open_err(f), PackageError::Incomplete { .. }));

    let mut f = file.clone();
    f[n - 24..n - 16].copy_from_slice(&(1u64 << 40).to_le_bytes());
    let err = open_err(f);
    assert!(
        matches!(err, PackageError::ManifestTooLarge { len, max } if len == 1 << 40 && max == MAX_MANIFEST_BYTES),
        "{err}"
    );

    let mut f = file.clone();
    f[n - 32..n - 24].copy_from_slice(&((off - 1) as u64).to_le_bytes());
    assert!(matches!(open_err(f), PackageError::ManifestRange { .. }));

    let mut f = file.clone();
    f[n - 32..n - 24].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(matches!(
        open_err(f),
        PackageError::ManifestRange {
            offset: u64::MAX,
            ..
        }
    ));

    // Manifest "starting" inside the header.
    let mut f = file.clone();
    let shifted = (n - 32 - 8) as u64;
    f[n - 32..n - 24].copy_from_slice(&8u64.to_le_bytes());
    f[n - 24..n - 16].copy_from_slice(&shifted.to_le_bytes());
    assert!(matches!(
        open_err(f),
        PackageError::ManifestRange { offset: 8, .. }
    ));

    let mut f = file.clone();
    f[off + len / 2] ^= 0x01;
    assert!(matches!(open_err(f), PackageError::ManifestChecksum { .. }));

    let f = with_manifest_bytes(&file, b"{\"frame_rate\": 30.0,");
    let err = open_err(f);
    assert!(matches!(err, PackageError::ManifestJson(_)), "{err}");
}

#[test]
fn manifest_version_must_match_header() {
    let f = edit_manifest(&sample_package(), |m| m["format_version"] = json!(2));
    assert!(matches!(
        open_err(f),
        PackageError::VersionMismatch {
            header: 1,
            manifest: 2
        }
    ));
}

fn chunk_index(file: &[u8], kind: &str, frame: Option<u32>, layer: Option<u32>) -> usize {
    let v = manifest_json(file);
    v["chunks"]
        .as_array()
        .expect("chunks")
        .iter()
        .position(|c| c["kind"] == kind && c["frame"] == json!(frame) && c["layer"] == json!(layer))
        .expect("chunk present")
}

#[test]
fn chunk_range_errors() {
    let file = sample_package();
    let (manifest_off, _) = manifest_range(&file);
    let mesh = chunk_index(&file, "mesh", None, None);

    let f = edit_manifest(&file, |m| m["chunks"][mesh]["offset"] = json!(0));
    assert!(matches!(
        open_err(f),
        PackageError::ChunkOutOfBounds { start: 16, .. }
    ));

    let f = edit_manifest(&file, |m| {
        m["chunks"][mesh]["offset"] = json!(manifest_off as u64 - 8)
    });
    assert!(matches!(open_err(f), PackageError::ChunkOutOfBounds { .. }));

    let f = edit_manifest(&file, |m| m["chunks"][mesh]["offset"] = json!(1u64 << 50));
    assert!(matches!(open_err(f), PackageError::ChunkOutOfBounds { .. }));

    let f = edit_manifest(&file, |m| m["chunks"][mesh]["offset"] = json!(u64::MAX - 4));
    assert!(matches!(open_err(f), PackageError::ChunkOverflow { .. }));

    let f = edit_manifest(&file, |m| m["chunks"][mesh]["size"] = json!(0));
    assert!(matches!(
        open_err(f),
        PackageError::ChunkOutOfBounds { size: 0, .. }
    ));

    // The second chunk moved onto the first.
    let f = edit_manifest(&file, |m| {
        let first = m["chunks"][0]["offset"].clone();
        m["chunks"][1]["offset"] = json!(first.as_u64().expect("offset") + 4);
    });
    assert!(matches!(
        open_err(f),
        PackageError::ChunkOverlap {
            first: 0,
            second: 1
        }
    ));
}

#[test]
fn counts_must_fit_chunk_sizes() {
    let file = sample_package();
    let f = edit_manifest(&file, |m| m["geometry"]["vertex_count"] = json!(5));
    let err = open_err(f);
    assert!(
        matches!(
            err,
            PackageError::ChunkSize {
                kind: ChunkKind::Mesh,
                size: 56,
                expected: 64,
                ..
            }
        ),
        "{err}"
    );

    let f = edit_manifest(&file, |m| m["geometry"]["triangle_count"] = json!(3));
    assert!(matches!(
        open_err(f),
        PackageError::ChunkSize {
            kind: ChunkKind::Mesh,
            ..
        }
    ));

    let p = chunk_index(&file, "positions", Some(0), None);
    let f = edit_manifest(&file, |m| m["chunks"][p]["size"] = json!(18));
    assert!(matches!(
        open_err(f),
        PackageError::ChunkSize {
            kind: ChunkKind::Positions,
            size: 18,
            expected: 24,
            ..
        }
    ));

    // A texture chunk smaller than its level payloads.
    let l = chunk_index(&file, "layer_texture", Some(0), Some(0));
    let f = edit_manifest(&file, |m| m["chunks"][l]["size"] = json!(100));
    assert!(matches!(
        open_err(f),
        PackageError::ChunkSize {
            kind: ChunkKind::LayerTexture,
            ..
        }
    ));

    let f = edit_manifest(&file, |m| m["geometry"]["vertex_count"] = json!(u32::MAX));
    assert!(
        matches!(open_err(f), PackageError::InvalidField { ref field, .. } if field == "geometry.vertex_count")
    );
}

#[test]
fn texture_limits() {
    let file = sample_package();
    let l = chunk_index(&file, "layer_texture", Some(1), Some(1));
    for (w, h, mips) in [(4096, 8, 1), (8, 0, 1), (0, 0, 1)] {
        let f = edit_manifest(&file, |m| {
            m["chunks"][l]["texture"]["width"] = json!(w);
            m["chunks"][l]["texture"]["height"] = json!(h);
            m["chunks"][l]["texture"]["mip_count"] = json!(mips);
        });
        let err = open_err(f);
        assert!(
            matches!(err, PackageError::TextureSize { max: 2048, .. }),
            "{w}x{h}: {err}"
        );
    }
    // 8x8 has at most 4 levels.
    let f = edit_manifest(&file, |m| m["chunks"][l]["texture"]["mip_count"] = json!(5));
    assert!(matches!(
        open_err(f),
        PackageError::MipCount {
            mips: 5,
            max: 4,
            ..
        }
    ));
    let f = edit_manifest(&file, |m| m["chunks"][l]["texture"]["mip_count"] = json!(0));
    assert!(matches!(
        open_err(f),
        PackageError::MipCount { mips: 0, .. }
    ));
    // Block-compressed index maps would corrupt labels.
    let mm = chunk_index(&file, "material_map", None, None);
    let f = edit_manifest(&file, |m| {
        m["chunks"][mm]["texture"]["format"] = json!("bc7_srgb")
    });
    assert!(matches!(
        open_err(f),
        PackageError::BadChunkEntry {
            kind: ChunkKind::MaterialMap,
            ..
        }
    ));
    let f = edit_manifest(&file, |m| m["chunks"][mm]["texture"] = json!(null));
    assert!(matches!(open_err(f), PackageError::BadChunkEntry { .. }));
    let f = edit_manifest(&file, |m| {
        m["chunks"][l]["texture"]["format"] = json!("astc_12x12")
    });
    assert!(matches!(open_err(f), PackageError::ManifestJson(_)));
}

#[test]
fn texture_header_must_match_manifest() {
    let file = sample_package();
    let l = chunk_index(&file, "layer_texture", Some(0), Some(1));
    let f = edit_manifest(&file, |m| {
        m["chunks"][l]["texture"]["format"] = json!("rgba8_unorm")
    });
    let mut pkg = open(f).expect("manifest alone is consistent");
    let err = pkg.read_texture(l).expect_err("KTX2 says sRGB");
    assert!(
        matches!(err, PackageError::TextureMismatch { index, .. } if index == l),
        "{err}"
    );
    assert!(pkg.verify().is_err());
}

#[test]
fn entry_errors() {
    let file = sample_package();
    let p1 = chunk_index(&file, "positions", Some(1), None);
    let f = edit_manifest(&file, |m| m["chunks"][p1]["frame"] = json!(2));
    assert!(matches!(
        open_err(f),
        PackageError::BadChunkEntry {
            kind: ChunkKind::Positions,
            ..
        }
    ));

    let f = edit_manifest(&file, |m| m["chunks"][p1]["frame"] = json!(0));
    assert!(matches!(
        open_err(f),
        PackageError::DuplicateChunk {
            kind: ChunkKind::Positions,
            frame: Some(0),
            ..
        }
    ));

    let f = edit_manifest(&file, |m| m["chunks"][p1]["frame"] = json!(null));
    assert!(matches!(open_err(f), PackageError::BadChunkEntry { .. }));

    let mesh = chunk_index(&file, "mesh", None, None);
    let f = edit_manifest(&file, |m| m["chunks"][mesh]["frame"] = json!(0));
    assert!(matches!(
        open_err(f),
        PackageError::BadChunkEntry {
            kind: ChunkKind::Mesh,
            ..
        }
    ));

    let l = chunk_index(&file, "layer_texture", Some(0), Some(1));
    let f = edit_manifest(&file, |m| m["chunks"][l]["layer"] = json!(2));
    assert!(matches!(open_err(f), PackageError::BadChunkEntry { .. }));

    // Remove frame 1's positions: required for every frame.
    let f = edit_manifest(&file, |m| {
        m["chunks"].as_array_mut().expect("chunks").remove(p1);
    });
    assert!(matches!(
        open_err(f),
        PackageError::MissingChunk {
            kind: ChunkKind::Positions,
            frame: Some(1),
            ..
        }
    ));

    // A layered package needs every layer of every frame.
    let f = edit_manifest(&file, |m| {
        m["chunks"].as_array_mut().expect("chunks").remove(l);
    });
    assert!(matches!(
        open_err(f),
        PackageError::MissingChunk {
            kind: ChunkKind::LayerTexture,
            frame: Some(0),
            layer: Some(1)
        }
    ));

    // frame_count far beyond the chunks fails at the first missing frame.
    let f = edit_manifest(&file, |m| m["frame_count"] = json!(1_000_000));
    assert!(matches!(
        open_err(f),
        PackageError::MissingChunk { frame: Some(2), .. }
    ));
}

#[test]
fn field_errors_name_the_field() {
    let file = sample_package();
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, Edit)> = vec![
        ("frame_rate", Box::new(|m| m["frame_rate"] = json!(0.0))),
        ("frame_count", Box::new(|m| m["frame_count"] = json!(0))),
        ("blend.k", Box::new(|m| m["blend"]["k"] = json!(3))),
        (
            "blend.gamma",
            Box::new(|m| m["blend"]["gamma"] = json!(-1.0)),
        ),
        ("layers", Box::new(|m| m["layers"] = json!(17))),
        (
            "cameras[0].forward",
            Box::new(|m| m["cameras"][0]["forward"] = json!([0.0, 0.0, 2.0])),
        ),
        (
            "cameras[1].width",
            Box::new(|m| m["cameras"][1]["width"] = json!(0)),
        ),
        (
            "cameras[0].fx",
            Box::new(|m| m["cameras"][0]["fx"] = json!(-5.0)),
        ),
        (
            "cameras[0].name",
            Box::new(|m| m["cameras"][0]["name"] = json!("")),
        ),
        (
            "materials[1].id",
            Box::new(|m| m["materials"][1]["id"] = json!(0)),
        ),
        (
            "materials[0].kd",
            Box::new(|m| m["materials"][0]["kd"] = json!([1.5, 0.0, 0.0])),
        ),
        (
            "materials[0].i_s",
            Box::new(|m| m["materials"][0]["i_s"] = json!(-0.1)),
        ),
        (
            "lights.lights",
            Box::new(|m| {
                let one = m["lights"]["lights"][0].clone();
                m["lights"]["lights"] =
                    json!([one.clone(), one.clone(), one.clone(), one.clone(), one]);
            }),
        ),
        (
            "lights.lights[0].direction",
            Box::new(|m| m["lights"]["lights"][0]["direction"] = json!([0.0, 0.0, 0.0])),
        ),
        (
            "texture_size",
            Box::new(|m| m["texture_size"] = json!(4096)),
        ),
        (
            "geometry.bounds",
            Box::new(|m| m["geometry"]["bounds"]["min"] = json!([1.0, 5.0, 0.0])),
        ),
        (
            "modes",
            Box::new(|m| m["modes"] = json!({"layered": false, "relit": false})),
        ),
        ("materials", Box::new(|m| m["materials"] = json!([]))),
    ];
    for (field, edit) in cases {
        let err = open_err(edit_manifest(&file, |m| edit(m)));
        match err {
            PackageError::InvalidField { field: ref got, .. } => assert_eq!(got, field, "{err}"),
            other => panic!("{field}: expected InvalidField, got {other}"),
        }
    }
}

#[test]
fn chunk_crc_is_checked_on_read() {
    let mut file = sample_package();
    let v = manifest_json(&file);
    let p0 = chunk_index(&file, "positions", Some(0), None);
    let at = v["chunks"][p0]["offset"].as_u64().expect("offset") as usize;
    file[at + 3] ^= 0x40;
    // The manifest is intact, so the package opens; frame 1 still reads.
    let mut pkg = open(file).expect("opens");
    pkg.read_positions(1).expect("frame 1 is intact");
    let err = pkg.read_positions(0).expect_err("frame 0 is corrupt");
    assert!(
        matches!(err, PackageError::ChunkChecksum { kind: ChunkKind::Positions, index, .. } if index == p0),
        "{err}"
    );
    assert!(err.to_string().contains("corrupt"));
    assert!(matches!(
        pkg.read_chunk(999),
        Err(PackageError::NoSuchChunk { index: 999, .. })
    ));
    let mesh = pkg.find(ChunkKind::Mesh, None, None).expect("mesh");
    assert!(matches!(
        pkg.read_texture(mesh),
        Err(PackageError::WrongKind { .. })
    ));
}

#[test]
fn forward_compatible_additions_are_ignored() {
    let file = sample_package();
    let detail = chunk_index(&file, "detail_map", None, None);
    // Unknown fields anywhere, and a chunk of a kind a newer writer added.
    let f = edit_manifest(&file, |m| {
        m["future_field"] = json!({"anything": [1, 2, 3]});
        m["cameras"][0]["distortion"] = json!([0.1, 0.0]);
        m["chunks"][detail]["kind"] = json!("hologram_v2");
    });
    let mut pkg = open(f).expect("additions are ignored");
    assert_eq!(pkg.manifest().chunks[detail].kind, ChunkKind::Unknown);
    assert_eq!(pkg.find(ChunkKind::DetailMap, None, None), None);
    let report = pkg.verify().expect("unknown chunks are CRC-checked only");
    assert_eq!(report.chunks, pkg.manifest().chunks.len());
}

#[test]
fn the_blend_rule_round_trips_and_defaults_to_the_paper() {
    use fvv_package::manifest::BlendRule;
    let file = sample_package();
    // The sample writes the unstructured lumigraph, spelt as the CLI does.
    assert_eq!(manifest_json(&file)["blend"]["rule"], json!("ulr"));
    assert_eq!(
        open(file.clone()).expect("opens").manifest().blend.rule,
        BlendRule::Ulr
    );
    let natural = edit_manifest(&file, |m| m["blend"]["rule"] = json!("natural"));
    assert_eq!(
        open(natural).expect("opens").manifest().blend.rule,
        BlendRule::Natural
    );
    // Written before the field existed: played by Eq. 1, as then.
    let old = edit_manifest(&file, |m| {
        m["blend"].as_object_mut().expect("object").remove("rule");
    });
    assert_eq!(
        open(old).expect("opens").manifest().blend.rule,
        BlendRule::Paper
    );
    let unknown = edit_manifest(&file, |m| m["blend"]["rule"] = json!("eq1"));
    assert!(matches!(open_err(unknown), PackageError::ManifestJson(_)));
}

/// The sample package with each layer's camera map as a deflated chunk
/// instead of an R8Uint texture (None: without camera maps).
fn package_with_deflated_maps(maps: Option<&[Vec<u8>]>) -> Result<Vec<u8>, PackageError> {
    let mut w = writer_with_geometry_v2();
    w.add_texture(
        ChunkKind::DetailMap,
        None,
        None,
        &ktx2(TextureFormat::Rgba16Float, 4, 4, 3, 2),
    )
    .expect("detail map");
    let cameras = manifest().cameras.len() as u8;
    let mut k = 0;
    for f in 0..FRAMES {
        for l in 0..LAYERS {
            w.add_texture(
                ChunkKind::LayerTexture,
                Some(f),
                Some(l),
                &ktx2(TextureFormat::Rgba8Srgb, 8, 8, 4, (10 * f + l) as u8),
            )
            .expect("layer");
            if let Some(maps) = maps {
                let bytes =
                    fvv_package::codec::camera_map::encode_camera_map(&maps[k], 8, 8, cameras)
                        .expect("encode map");
                w.add_camera_map(Some(f), l, &bytes).expect("camera map");
            }
            k += 1;
        }
    }
    w.finish(manifest_v2())
}

#[test]
fn deflated_camera_maps_round_trip_through_a_package() {
    let cameras = manifest().cameras.len() as u8;
    let maps: Vec<Vec<u8>> = (0..FRAMES * LAYERS)
        .map(|k| {
            (0..64u32)
                .map(|i| ((i / 8 + i % 8 + k) % (u32::from(cameras) + 1)) as u8)
                .collect()
        })
        .collect();
    let bytes = package_with_deflated_maps(Some(&maps)).expect("complete");
    let mut pkg = Package::from_reader(Cursor::new(bytes)).expect("opens");
    let mut k = 0;
    for f in 0..FRAMES {
        for l in 0..LAYERS {
            let index = pkg
                .lookup(ChunkKind::CameraMapDeflate, f, Some(l))
                .expect("map chunk");
            let map = pkg.read_camera_map(index).expect("decodes");
            assert_eq!((map.width, map.height), (8, 8));
            assert_eq!(map.values, maps[k], "frame {f} layer {l}");
            k += 1;
        }
    }
    pkg.verify().expect("verifies");
}

#[test]
fn a_layered_package_without_camera_maps_is_refused() {
    assert!(matches!(
        package_with_deflated_maps(None),
        Err(PackageError::MissingChunk {
            kind: ChunkKind::CameraMapDeflate,
            frame: Some(0),
            layer: Some(0),
        })
    ));
}

#[test]
fn version_2_geometry_round_trips() {
    let mut pkg = open(sample_package_v2()).expect("valid package");
    let m = pkg.manifest().clone();
    assert_eq!(m.format_version, 2);
    assert!(m.chunks.iter().all(|c| c.kind != ChunkKind::Normals));
    let b = bounds();
    for f in 0..FRAMES {
        let p = pkg.read_positions(f).expect("positions");
        assert_eq!(p.len(), 4);
        for (got, want) in p.iter().zip(positions(f)) {
            assert!((*got - want).abs().cmple(b.max_error() + 1e-6).all());
        }
        // The quad's normals, from its exact positions.
        let exact = positions(f);
        let tri = |a: usize, b: usize, c: usize| (exact[b] - exact[a]).cross(exact[c] - exact[a]);
        let (t0, t1) = (tri(0, 1, 2), tri(0, 2, 3));
        let want = [t0 + t1, t0, t0 + t1, t1].map(|n| n.normalize());
        let n = pkg.read_normals(f).expect("normals");
        for (got, want) in n.iter().zip(want) {
            assert!(
                got.angle_between(want).to_degrees() < 0.01,
                "{got} vs {want}"
            );
        }
    }
    pkg.verify().expect("every chunk decodes");
}

/// A version-2 package of a moving grid of `side × side` vertices whose
/// last column is split off by a UV seam into copies of the first (a
/// cylinder's seam), `frames` frames, keyframes every `interval`.
fn grid_package(side: u32, frames: u32, interval: u32) -> (Vec<u8>, Vec<Vec<Vec3>>) {
    use fvv_package::codec::mesh::{encode_mesh, encode_sources};
    use fvv_package::codec::positions::QuantBounds;
    use fvv_package::codec::predicted::SequenceEncoder;
    use glam::Vec2;
    let ring = side - 1; // welded vertices per row
    let welded = |f: u32| -> Vec<Vec3> {
        let t = f as f32 / 30.0;
        (0..side * ring)
            .map(|i| {
                let (r, c) = (i / ring, i % ring);
                let a = std::f32::consts::TAU * c as f32 / ring as f32 + 0.3 * t;
                let rad = 0.3 + 0.05 * (2.0 * t + r as f32 * 0.4).sin();
                Vec3::new(rad * a.cos(), r as f32 * 0.1 + 0.02 * t, rad * a.sin())
            })
            .collect()
    };
    let sources: Vec<u32> = (0..side * side)
        .map(|i| {
            let (r, c) = (i / side, i % side);
            r * ring + c % ring
        })
        .collect();
    let uvs: Vec<Vec2> = (0..side * side)
        .map(|i| Vec2::new((i % side) as f32, (i / side) as f32) / (side - 1) as f32)
        .collect();
    let mut indices = Vec::new();
    for r in 0..side - 1 {
        for c in 0..side - 1 {
            let v = r * side + c;
            indices.extend([v, v + side, v + 1, v + 1, v + side, v + side + 1]);
        }
    }
    let all: Vec<Vec<Vec3>> = (0..frames).map(welded).collect();
    let bounds = QuantBounds::around(all.iter().map(Vec::as_slice)).expect("box");
    let mut w = fvv_package::PackageWriter::new(Vec::new()).expect("header");
    w.add_chunk(
        ChunkKind::Mesh,
        None,
        &encode_mesh(&indices, &uvs).expect("mesh"),
    )
    .expect("mesh");
    w.add_chunk(
        ChunkKind::VertexSources,
        None,
        &encode_sources(&sources, side * ring).expect("sources"),
    )
    .expect("sources");
    let mut enc = SequenceEncoder::new(bounds, interval).expect("encoder");
    for (f, p) in all.iter().enumerate() {
        let b = enc.encode_next(p).expect("frame");
        w.add_chunk(ChunkKind::PredictedPositions, Some(f as u32), &b)
            .expect("positions");
    }
    add_material_map(&mut w);
    let mut m = manifest_v2();
    m.frame_count = frames;
    m.modes.layered = false;
    m.geometry.vertex_count = side * side;
    m.geometry.triangle_count = indices.len() as u32 / 3;
    m.geometry.source_vertex_count = side * ring;
    m.geometry.keyframe_interval = interval;
    m.geometry.bounds = bounds;
    let split: Vec<Vec<Vec3>> = all
        .iter()
        .map(|p| sources.iter().map(|&s| p[s as usize]).collect())
        .collect();
    (w.finish(m).expect("complete"), split)
}

#[test]
fn predicted_positions_decode_the_same_in_any_order() {
    let (file, exact) = grid_package(12, 23, 8);
    let mut pkg = open(file.clone()).expect("opens");
    let bound = pkg.manifest().geometry.bounds.max_error() + 1e-6;
    let in_order: Vec<(Vec<Vec3>, Vec<Vec3>)> = (0..23)
        .map(|f| {
            (
                pkg.read_positions(f).expect("positions"),
                pkg.read_normals(f).expect("normals"),
            )
        })
        .collect();
    for (f, (p, n)) in in_order.iter().enumerate() {
        for (got, want) in p.iter().zip(&exact[f]) {
            assert!((*got - *want).abs().cmple(bound).all(), "frame {f}");
        }
        // The seam's copies have their source's position and normal.
        for r in 0..12 {
            assert_eq!(p[r * 12 + 11], p[r * 12], "frame {f} row {r}");
            assert_eq!(n[r * 12 + 11], n[r * 12], "frame {f} row {r}");
        }
    }
    // Backwards, across keyframes, repeated, from a fresh reader: bit-identical.
    let mut fresh = open(file).expect("opens");
    for f in [22u32, 3, 3, 17, 16, 0, 9, 8, 7, 21] {
        assert_eq!(
            fresh.read_positions(f).expect("positions"),
            in_order[f as usize].0
        );
        assert_eq!(
            fresh.read_normals(f).expect("normals"),
            in_order[f as usize].1
        );
    }
    // Steady motion makes most frames smaller than their keyframe.
    let sizes: Vec<u64> = pkg
        .manifest()
        .chunks
        .iter()
        .filter(|c| c.kind == ChunkKind::PredictedPositions)
        .map(|c| c.size)
        .collect();
    let predicted: Vec<u64> = sizes
        .iter()
        .enumerate()
        .filter(|(f, _)| f % 8 >= 2)
        .map(|(_, s)| *s)
        .collect();
    assert!(predicted.iter().all(|&s| s < sizes[0]), "{sizes:?}");
}

#[test]
fn version_2_geometry_errors() {
    let (file, _) = grid_package(6, 5, 4);
    // A keyframe interval the writer did not use: frame 1 needs frame 0,
    // which now lies before its keyframe.
    let f = edit_manifest(&file, |m| m["geometry"]["keyframe_interval"] = json!(1));
    let mut pkg = open(f).expect("the manifest is consistent");
    assert!(matches!(
        pkg.read_positions(1),
        Err(PackageError::Positions(_))
    ));
    assert!(matches!(pkg.verify(), Err(PackageError::Positions(_))));
    for (field, value) in [
        ("source_vertex_count", 0),
        ("source_vertex_count", 37),
        ("keyframe_interval", 0),
    ] {
        let f = edit_manifest(&file, |m| m["geometry"][field] = json!(value));
        let err = open_err(f);
        assert!(
            matches!(err, PackageError::InvalidField { field: ref got, .. } if *got == format!("geometry.{field}")),
            "{field} = {value}: {err}"
        );
    }
    // Fewer welded vertices than the sources name.
    let f = edit_manifest(&file, |m| m["geometry"]["source_vertex_count"] = json!(20));
    let mut pkg = open(f).expect("opens");
    assert!(matches!(
        pkg.read_positions(0),
        Err(PackageError::VertexSources(_))
    ));
    // Version-2 kinds in a version-1 package, and a version-2 package
    // without its vertex sources.
    let mut v1 = edit_manifest(&file, |m| m["format_version"] = json!(1));
    v1[8..12].copy_from_slice(&1u32.to_le_bytes());
    assert!(matches!(
        open_err(v1),
        PackageError::BadChunkEntry {
            kind: ChunkKind::VertexSources,
            ..
        }
    ));
    let f = edit_manifest(&file, |m| {
        let chunks = m["chunks"].as_array_mut().expect("chunks");
        chunks.retain(|c| c["kind"] != "vertex_sources");
    });
    assert!(matches!(
        open_err(f),
        PackageError::MissingChunk {
            kind: ChunkKind::VertexSources,
            ..
        }
    ));
    // A damaged residual stream.
    let p = chunk_index(&file, "predicted_positions", Some(2), None);
    let m = manifest_json(&file);
    let (off, size) = (
        m["chunks"][p]["offset"].as_u64().expect("offset") as usize,
        m["chunks"][p]["size"].as_u64().expect("size") as usize,
    );
    let mut bad = file.clone();
    bad[off + 4..off + size].fill(0xFF);
    let f = edit_manifest(&bad, |m| {
        m["chunks"][p]["crc32"] = json!(fvv_package::crc32(&bad[off..off + size]));
    });
    let mut pkg = open(f).expect("opens");
    pkg.read_positions(1).expect("frame 1 is intact");
    assert!(matches!(
        pkg.read_positions(2),
        Err(PackageError::Positions(_))
    ));
}
