//! A layered export of the built-in sample read back through the package
//! reader: every chunk verifies, each camera map is the layer's exactly,
//! positions keep their stated bound, the colour survives ASTC 8x8, and a
//! cancelled export leaves nothing that looks like a package.

use fvv_core::progress::Progress;
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_export::camera::readable_texels;
use fvv_export::layered::READ_RADIUS;
use fvv_export::{LayeredParams, decode_level, export_layered};
use fvv_package::{ChunkKind, Package, TextureFormat};

const UV: u32 = 64;

fn sample(dir: &std::path::Path) -> Sequence {
    let params = fvv_samples::SampleParams {
        frames: 2,
        image_size: 96,
        uv_size: UV,
        ..Default::default()
    };
    fvv_samples::write_sample(dir, &params, &|_, _| {}).expect("sample");
    Sequence::open(dir, SequenceParams::default()).expect("sequence")
}

#[test]
fn a_layered_export_reads_back() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let seq = sample(&tmp.path().join("scene"));
    let out = tmp.path().join("take.fvvpkg");
    let params = LayeredParams {
        uv_size: UV,
        layers: 2,
        ..LayeredParams::default()
    };
    let report = export_layered(&seq, &out, &params, &Progress::new())
        .expect("export")
        .expect("not cancelled");
    assert_eq!((report.frames, report.layers), (2, 2));
    assert!(
        report.vertices.0 >= report.vertices.1,
        "{:?}",
        report.vertices
    );
    assert_eq!(report.bytes, std::fs::metadata(&out).expect("file").len());
    let mut pkg = Package::open(&out).expect("opens");
    pkg.verify().expect("every chunk verifies");
    let m = pkg.manifest().clone();
    assert_eq!(m.cameras.len(), seq.cameras().len());
    assert_eq!(m.texture_size, UV);
    // What was left out: layers beyond λ = 2 and the mips, at the fixed
    // rate of ASTC 8x8 (16 bytes per 8×8 block), and the unread blocks
    // zlib removed (the layer chunks as stored against the same KTX2
    // files without supercompression).
    assert_eq!(m.skipped, report.skipped);
    let kinds: Vec<&str> = m.skipped.iter().map(|s| s.kind.as_str()).collect();
    let beyond = (seq.cameras().len() - 2) as u64;
    assert_eq!(
        m.skipped[0].kind,
        format!("layers 2..{}", seq.cameras().len())
    );
    assert_eq!(m.skipped[0].bytes, beyond * 2 * (UV as u64 / 8).pow(2) * 16);
    // 64² at 8x8: mips 32², 16², 8², 4², 2², 1² take 16, 4, 1, 1, 1, 1 blocks.
    assert_eq!(m.skipped[1].kind, "layer mips");
    assert_eq!(m.skipped[1].bytes, (16 + 4 + 1 + 1 + 1 + 1) * 16 * 2 * 2);
    let layer_bytes = report
        .bytes_by_kind
        .iter()
        .find(|(k, _)| k == "layers")
        .map(|(_, b)| *b)
        .expect("layers");
    let plain: u64 = (0..2u32)
        .flat_map(|f| (0..2u32).map(move |l| (f, l)))
        .map(|(f, l)| {
            let i = pkg
                .lookup(ChunkKind::LayerTexture, f, Some(l))
                .expect("layer");
            let tex = pkg.read_texture(i).expect("texture");
            let level = tex.level(0).expect("base");
            fvv_package::ktx2::write_ktx2(tex.format, UV, UV, &[level])
                .expect("plain")
                .len() as u64
        })
        .sum();
    assert_eq!(kinds[2], "unread texel blocks");
    assert_eq!(m.skipped[2].bytes, plain - layer_bytes);
    assert!(report.unused_cameras.len() < seq.cameras().len());
    let atlas = seq.atlas(UV).expect("atlas");
    let covered: Vec<bool> = atlas.texels.tri.iter().map(|&t| t != u32::MAX).collect();
    let readable = readable_texels(&covered, UV, READ_RADIUS);
    for f in 0..2u32 {
        let stack = seq.layer_stack(f as usize, UV, 2).expect("layers");
        let positions = pkg.read_positions(f).expect("positions");
        assert_eq!(positions.len(), m.geometry.vertex_count as usize);
        let err = m.geometry.bounds.max_error();
        let truth = seq.positions(f as usize).expect("positions");
        // Every package vertex is its capture vertex within the bound, and
        // has the capture mesh's normal there (the package stores none).
        let source = &fvv_export::layered::split_at_seams(&seq).source;
        let normals = pkg.read_normals(f).expect("normals");
        let want = fvv_core::mesh::vertex_normals(&truth, &seq.scene().topology.tris);
        let mut worst = 0f32;
        for ((p, n), &s) in positions.iter().zip(&normals).zip(source) {
            let t = truth[s as usize];
            assert!(
                ((t - *p).abs() - err).max_element() <= 1e-5,
                "{p} is not {t}"
            );
            worst = worst.max(n.angle_between(want[s as usize]).to_degrees());
        }
        assert!(worst < 0.5, "frame {f}: a normal is {worst}° off");
        for l in 0..2u32 {
            let layer = &stack.layers[l as usize];
            let i = pkg
                .lookup(ChunkKind::CameraMapDeflate, f, Some(l))
                .expect("camera map");
            let map = pkg.read_camera_map(i).expect("decodes");
            // Exact where a renderer can read it; the far gutter names none.
            let alpha: Vec<u8> = layer
                .as_raw()
                .chunks_exact(4)
                .zip(&readable)
                .map(|(p, &r)| if r { p[3] } else { 0 })
                .collect();
            assert_eq!(
                map.values, alpha,
                "frame {f} layer {l}: the camera map is exact"
            );
            let i = pkg
                .lookup(ChunkKind::LayerTexture, f, Some(l))
                .expect("layer texture");
            let tex = pkg.read_texture(i).expect("texture");
            let base = tex.level(0).expect("base level");
            let rgba = decode_level(TextureFormat::Astc8x8Srgb, base, UV, UV).expect("decodes");
            let covered: Vec<bool> = alpha.iter().map(|&a| a != 0).collect();
            let psnr = fvv_export::metrics::psnr_rgb(&rgba, layer.as_raw(), Some(&covered));
            assert!(psnr > 28.0, "frame {f} layer {l}: {psnr:.1} dB");
        }
    }
}

#[test]
fn a_cancelled_export_leaves_no_package() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let seq = sample(&tmp.path().join("scene"));
    let out = tmp.path().join("take.fvvpkg");
    let progress = Progress::new();
    progress.cancel();
    let params = LayeredParams {
        uv_size: UV,
        layers: 1,
        ..LayeredParams::default()
    };
    let r = export_layered(&seq, &out, &params, &progress).expect("no error");
    assert!(r.is_none(), "cancelled");
    assert!(!out.exists(), "no package");
    assert!(
        !fvv_package::container::partial_path(&out).exists(),
        "no partial file"
    );
}

/// The gutter the export drops is never read: every held-out and capture
/// view renders the same from the layers with and without it.
#[test]
fn the_dropped_gutter_is_never_read() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let seq = sample(&tmp.path().join("scene"));
    let scene = seq.scene();
    let atlas = seq.atlas(UV).expect("atlas");
    let covered: Vec<bool> = atlas.texels.tri.iter().map(|&t| t != u32::MAX).collect();
    let readable = readable_texels(&covered, UV, READ_RADIUS);
    let stack = seq.layer_stack(0, UV, 3).expect("layers");
    let mut trimmed = stack.clone();
    let mut dropped = 0;
    for layer in &mut trimmed.layers {
        for (p, &r) in layer.chunks_exact_mut(4).zip(&readable) {
            if !r && p[3] != 0 {
                // Colour too, so a read would show.
                p.copy_from_slice(&[255, 0, 255, 0]);
                dropped += 1;
            }
        }
    }
    assert!(
        dropped > 0,
        "the sample's gutter is wider than the taps reach"
    );
    let positions = seq.positions(0).expect("positions");
    let rp = fvv_core::render::RenderParams::default();
    for c in scene.capture.iter().chain(&scene.heldout) {
        let cam = &scene.cameras[*c];
        let a =
            fvv_core::render::render(cam, &scene.topology, &positions, &stack, seq.cameras(), &rp)
                .expect("render");
        let b = fvv_core::render::render(
            cam,
            &scene.topology,
            &positions,
            &trimmed,
            seq.cameras(),
            &rp,
        )
        .expect("render");
        assert!(a.data == b.data, "{}: a dropped texel was read", cam.name);
    }
}
