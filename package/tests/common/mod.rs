//! Small but complete packages for the tests: two frames, a quad of two
//! triangles, two layers, both modes; [`sample_package`] in format version
//! 1 with every kind of that version, [`sample_package_v2`] as the
//! exporter writes today.

#![allow(dead_code, reason = "each test file uses part of the helpers")]

use fvv_package::codec::mesh::encode_mesh;
use fvv_package::codec::normals::encode_normals;
use fvv_package::codec::positions::{QuantBounds, encode_positions};
use fvv_package::container::FOOTER_MAGIC;
use fvv_package::ktx2::write_ktx2;
use fvv_package::manifest::{
    BlendParams, BlendRule, DefaultLights, Geometry, Manifest, Material, Modes, RuntimeCamera,
    Skipped,
};
use fvv_package::{ChunkKind, PackageWriter, TextureFormat, crc32};
use glam::{Vec2, Vec3};

pub const FRAMES: u32 = 2;
pub const LAYERS: u32 = 2;

pub fn indices() -> Vec<u32> {
    vec![0, 1, 2, 0, 2, 3]
}

pub fn uvs() -> Vec<Vec2> {
    vec![
        Vec2::new(0.0, 0.0),
        Vec2::new(1.0, 0.0),
        Vec2::new(1.0, 1.0),
        Vec2::new(0.0, 1.0),
    ]
}

pub fn positions(frame: u32) -> Vec<Vec3> {
    let dz = 0.1 * frame as f32;
    vec![
        Vec3::new(-0.5, 0.0, dz),
        Vec3::new(0.5, 0.0, dz),
        Vec3::new(0.5, 1.7, 0.25 * dz),
        Vec3::new(-0.5, 1.7, 0.0),
    ]
}

pub fn normals(frame: u32) -> Vec<Vec3> {
    let t = 0.2 * frame as f32;
    vec![
        Vec3::new(0.0, t, 1.0).normalize(),
        Vec3::Z,
        Vec3::new(0.3, 0.1, 0.9).normalize(),
        Vec3::new(-0.1, -0.2, -1.0).normalize(),
    ]
}

pub fn bounds() -> QuantBounds {
    let frames: Vec<Vec<Vec3>> = (0..FRAMES).map(positions).collect();
    QuantBounds::around(frames.iter().map(Vec::as_slice)).expect("finite")
}

/// Deterministic level payloads for a texture.
pub fn levels(format: TextureFormat, w: u32, h: u32, mips: u32, seed: u8) -> Vec<Vec<u8>> {
    (0..mips)
        .map(|l| {
            let n = format.level_bytes(w, h, l) as usize;
            (0..n)
                .map(|i| {
                    (i as u8)
                        .wrapping_mul(13)
                        .wrapping_add(seed)
                        .wrapping_add(l as u8)
                })
                .collect()
        })
        .collect()
}

pub fn ktx2(format: TextureFormat, w: u32, h: u32, mips: u32, seed: u8) -> Vec<u8> {
    let lv = levels(format, w, h, mips, seed);
    let refs: Vec<&[u8]> = lv.iter().map(Vec::as_slice).collect();
    write_ktx2(format, w, h, &refs).expect("valid texture")
}

/// [`ktx2`] with zlib supercompression (the exporter's layer textures).
pub fn ktx2_zlib(format: TextureFormat, w: u32, h: u32, mips: u32, seed: u8) -> Vec<u8> {
    let lv = levels(format, w, h, mips, seed);
    let refs: Vec<&[u8]> = lv.iter().map(Vec::as_slice).collect();
    fvv_package::ktx2::write_ktx2_with(
        format,
        w,
        h,
        &refs,
        fvv_package::ktx2::Supercompression::Zlib,
    )
    .expect("valid texture")
}

fn camera(name: &str, x: f32) -> RuntimeCamera {
    RuntimeCamera {
        name: name.into(),
        position: Vec3::new(x, 1.0, 3.0),
        forward: Vec3::new(-x, 0.0, -3.0).normalize(),
        up: Vec3::Y,
        width: 640,
        height: 480,
        fx: 500.0,
        fy: 500.0,
        cx: 320.0,
        cy: 240.0,
    }
}

/// The manifest's fields before the writer adds version and chunks.
pub fn manifest() -> Manifest {
    let mut cams = vec![camera("cam0", 0.0), camera("cam1", 1.0)];
    // Keep `up` orthogonal to `forward` for the tilted camera.
    let f = cams[1].forward;
    cams[1].up = (Vec3::Y - f * f.dot(Vec3::Y)).normalize();
    Manifest {
        format_version: 0,
        frame_rate: 30.0,
        frame_count: FRAMES,
        cameras: cams,
        blend: BlendParams {
            k: 2,
            gamma: 0.7,
            rule: BlendRule::Ulr,
        },
        layers: LAYERS,
        modes: Modes {
            layered: true,
            relit: true,
        },
        materials: vec![
            Material {
                id: 0,
                name: "skin".into(),
                kd: Vec3::new(0.8, 0.6, 0.5),
                i_s: 0.1,
                rho: 1.0,
            },
            Material {
                id: 1,
                name: "cloth".into(),
                kd: Vec3::new(0.2, 0.3, 0.7),
                i_s: 0.0,
                rho: 0.5,
            },
        ],
        lights: DefaultLights::default(),
        detail_range: 0.0,
        geometry: Geometry {
            vertex_count: 4,
            triangle_count: 2,
            bounds: bounds(),
            source_vertex_count: 0,
            keyframe_interval: 0,
        },
        texture_size: 8,
        chunks: Vec::new(),
        skipped: vec![Skipped {
            kind: "layer 2".into(),
            reason: "λ capped at 2 for the sample".into(),
            bytes: 1234,
        }],
    }
}

/// A complete version-1 package in memory, written through the public
/// writer: positions and normals per mesh vertex, camera maps as KTX2.
pub fn sample_package() -> Vec<u8> {
    let mut w = PackageWriter::with_version(Vec::new(), 1).expect("header");
    w.add_chunk(
        ChunkKind::Mesh,
        None,
        &encode_mesh(&indices(), &uvs()).expect("mesh"),
    )
    .expect("mesh chunk");
    w.add_texture(
        ChunkKind::MaterialMap,
        None,
        None,
        &ktx2(TextureFormat::R8Uint, 8, 8, 1, 1),
    )
    .expect("material map");
    w.add_texture(
        ChunkKind::DetailMap,
        None,
        None,
        &ktx2(TextureFormat::Rgba16Float, 4, 4, 3, 2),
    )
    .expect("detail map");
    for f in 0..FRAMES {
        w.add_chunk(
            ChunkKind::Positions,
            Some(f),
            &encode_positions(&positions(f), &bounds()).expect("positions"),
        )
        .expect("positions chunk");
        w.add_chunk(
            ChunkKind::Normals,
            Some(f),
            &encode_normals(&normals(f)).expect("normals"),
        )
        .expect("normals chunk");
        for l in 0..LAYERS {
            // Layer 1 supercompressed, as the exporter writes layers, so
            // the mutations reach the inflating reader too.
            let make = if l == 1 { ktx2_zlib } else { ktx2 };
            w.add_texture(
                ChunkKind::LayerTexture,
                Some(f),
                Some(l),
                &make(TextureFormat::Rgba8Srgb, 8, 8, 4, (10 * f + l) as u8),
            )
            .expect("layer");
            w.add_texture(
                ChunkKind::CameraMap,
                Some(f),
                Some(l),
                &ktx2(TextureFormat::R8Uint, 8, 8, 1, (20 * f + l) as u8),
            )
            .expect("camera map");
        }
    }
    w.finish(manifest()).expect("complete")
}

/// Keyframe interval of [`sample_package_v2`].
pub const KEYFRAME_INTERVAL: u32 = 30;

/// The manifest of [`sample_package_v2`] before the writer adds version
/// and chunks: the quad's four vertices are their own sources.
pub fn manifest_v2() -> Manifest {
    let mut m = manifest();
    m.geometry.source_vertex_count = 4;
    m.geometry.keyframe_interval = KEYFRAME_INTERVAL;
    m
}

/// The version-2 geometry chunks of [`positions`] (kind, frame, bytes):
/// the mesh, its vertex sources (each vertex its own) and every frame's
/// predicted positions.
pub fn geometry_v2() -> Vec<(ChunkKind, Option<u32>, Vec<u8>)> {
    use fvv_package::codec::mesh::encode_sources;
    use fvv_package::codec::predicted::SequenceEncoder;
    let mut chunks = vec![
        (
            ChunkKind::Mesh,
            None,
            encode_mesh(&indices(), &uvs()).expect("mesh"),
        ),
        (
            ChunkKind::VertexSources,
            None,
            encode_sources(&[0, 1, 2, 3], 4).expect("sources"),
        ),
    ];
    let mut enc = SequenceEncoder::new(bounds(), KEYFRAME_INTERVAL).expect("encoder");
    for f in 0..FRAMES {
        let b = enc.encode_next(&positions(f)).expect("positions");
        chunks.push((ChunkKind::PredictedPositions, Some(f), b));
    }
    chunks
}

/// A writer of the current version holding [`geometry_v2`] and the shared
/// material map (what a relit package needs besides its own chunks).
pub fn writer_with_geometry_v2() -> PackageWriter<Vec<u8>> {
    let mut w = PackageWriter::new(Vec::new()).expect("header");
    for (k, f, b) in geometry_v2() {
        w.add_chunk(k, f, &b).expect("geometry chunk");
    }
    add_material_map(&mut w);
    w
}

/// Adds an 8×8 material map shared by every frame.
pub fn add_material_map(w: &mut PackageWriter<Vec<u8>>) {
    w.add_texture(
        ChunkKind::MaterialMap,
        None,
        None,
        &ktx2(TextureFormat::R8Uint, 8, 8, 1, 1),
    )
    .expect("material map");
}

/// A complete package of the current format version in memory: geometry
/// as [`geometry_v2`], one zlib layer and one plain one per frame,
/// deflated camera maps, shared material and detail maps.
pub fn sample_package_v2() -> Vec<u8> {
    use fvv_package::codec::camera_map::encode_camera_map;
    let mut w = writer_with_geometry_v2();
    for f in 0..FRAMES {
        for l in 0..LAYERS {
            let make = if l == 1 { ktx2_zlib } else { ktx2 };
            w.add_texture(
                ChunkKind::LayerTexture,
                Some(f),
                Some(l),
                &make(TextureFormat::Rgba8Srgb, 8, 8, 4, (10 * f + l) as u8),
            )
            .expect("layer");
            let map: Vec<u8> = (0..64u32).map(|i| ((i / 8 + f + l) % 3) as u8).collect();
            w.add_camera_map(
                Some(f),
                l,
                &encode_camera_map(&map, 8, 8, 2).expect("camera map"),
            )
            .expect("camera map chunk");
        }
    }
    w.finish(manifest_v2()).expect("complete")
}

/// Where the manifest lies, read from the footer.
pub fn manifest_range(file: &[u8]) -> (usize, usize) {
    let f = &file[file.len() - 32..];
    let off = u64::from_le_bytes(f[0..8].try_into().expect("8 bytes")) as usize;
    let len = u64::from_le_bytes(f[8..16].try_into().expect("8 bytes")) as usize;
    (off, len)
}

/// The manifest as a JSON value.
pub fn manifest_json(file: &[u8]) -> serde_json::Value {
    let (off, len) = manifest_range(file);
    serde_json::from_slice(&file[off..off + len]).expect("json")
}

/// The file with its manifest bytes replaced and a matching footer.
pub fn with_manifest_bytes(file: &[u8], json: &[u8]) -> Vec<u8> {
    let (off, _) = manifest_range(file);
    let mut out = file[..off].to_vec();
    out.extend_from_slice(json);
    out.extend_from_slice(&(off as u64).to_le_bytes());
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32(json).to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&FOOTER_MAGIC);
    out
}

/// The file with its manifest edited as JSON (CRC and footer kept valid).
pub fn edit_manifest(file: &[u8], edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    let mut v = manifest_json(file);
    edit(&mut v);
    with_manifest_bytes(file, &serde_json::to_vec(&v).expect("serialise"))
}
