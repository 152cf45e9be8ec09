//! Every encoder against its decoder on small synthetic images: PSNR floors
//! that a broken encoder (or a decoder reading the wrong channel order)
//! fails, level sizes from the block arithmetic, KTX2 files the package
//! reader accepts, and the camera map through both designs.

use fvv_export::camera::{spaced_alpha_layer, split_layer, wrong_camera_rate};
use fvv_export::metrics::psnr_rgb;
use fvv_export::{EncodeParams, decode_level, encode_level, encode_rgba};
use fvv_package::TextureFormat;
use fvv_package::codec::camera_map::{decode_camera_map, encode_camera_map};
use fvv_package::ktx2::parse_ktx2;

/// A smooth colour gradient with a soft diagonal ramp in alpha.
fn gradient(w: u32, h: u32) -> Vec<u8> {
    let mut v = Vec::with_capacity((w * h * 4) as usize);
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f32 / w as f32, y as f32 / h as f32);
            v.extend_from_slice(&[
                (40.0 + 180.0 * fx) as u8,
                (30.0 + 150.0 * fy) as u8,
                (200.0 - 120.0 * fx * fy) as u8,
                255,
            ]);
        }
    }
    v
}

/// PSNR floors on the gradient: measured values lie several dB above.
const FLOORS: [(TextureFormat, f64); 6] = [
    (TextureFormat::Bc7Srgb, 40.0),
    (TextureFormat::Astc4x4Srgb, 40.0),
    (TextureFormat::Etc2Rgb8Srgb, 34.0),
    (TextureFormat::Etc2Rgba8Srgb, 34.0),
    (TextureFormat::Astc6x6Srgb, 36.0),
    (TextureFormat::Astc8x8Srgb, 32.0),
];

#[test]
fn every_format_round_trips_above_its_floor() {
    // 68x52: not a multiple of 6 or 8, so partial blocks are exercised.
    let (w, h) = (68, 52);
    let src = gradient(w, h);
    for (format, floor) in FLOORS {
        let level = encode_level(&src, w, h, format, Default::default()).expect("encodes");
        assert_eq!(
            level.len() as u64,
            format.level_bytes(w, h, 0),
            "{format:?}"
        );
        let back = decode_level(format, &level, w, h).expect("decodes");
        assert_eq!(back.len(), src.len());
        let psnr = psnr_rgb(&src, &back, None);
        assert!(psnr >= floor, "{format:?}: {psnr:.2} dB < {floor} dB");
    }
}

#[test]
fn a_solid_colour_keeps_its_channels() {
    // Red stays red: catches a decoder or encoder that swaps R and B.
    let (w, h) = (16, 16);
    let src: Vec<u8> = (0..w * h).flat_map(|_| [220u8, 40, 10, 255]).collect();
    for (format, _) in FLOORS {
        let level = encode_level(&src, w, h, format, Default::default()).expect("encodes");
        let back = decode_level(format, &level, w, h).expect("decodes");
        let p = &back[..4];
        assert!(
            p[0] > 200 && p[1] < 60 && p[2] < 30,
            "{format:?} decoded {p:?}"
        );
    }
}

#[test]
fn mip_chains_have_block_sized_levels_and_make_valid_ktx2() {
    let (w, h) = (40, 24);
    let src = gradient(w, h);
    let params = EncodeParams {
        mips: true,
        ..EncodeParams::default()
    };
    for (format, _) in FLOORS {
        let tex = encode_rgba(&src, w, h, format, &params).expect("encodes");
        // 40x24, 20x12, 10x6, 5x3, 2x1, 1x1.
        assert_eq!(tex.levels.len(), 6, "{format:?}");
        for (i, level) in tex.levels.iter().enumerate() {
            assert_eq!(
                level.len() as u64,
                format.level_bytes(w, h, i as u32),
                "{format:?} level {i}"
            );
        }
        let file = tex.to_ktx2().expect("writes");
        let view = parse_ktx2(&file).expect("the package reader accepts it");
        assert_eq!(view.format, format);
        assert_eq!((view.width, view.height), (w, h));
        assert_eq!(view.levels.len(), 6);
        assert_eq!(view.levels[0], tex.levels[0].as_slice());
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let f = TextureFormat::Bc7Srgb;
    assert!(encode_level(&[0; 15], 2, 2, f, Default::default()).is_err());
    assert!(encode_level(&[], 0, 0, f, Default::default()).is_err());
    assert!(encode_level(&[0; 16], 2, 2, TextureFormat::R8Uint, Default::default()).is_err());
    assert!(decode_level(f, &[0; 15], 4, 4).is_err());
    assert!(decode_level(TextureFormat::Astc6x6Srgb, &[0; 16], 7, 6).is_err());
    assert!(decode_level(TextureFormat::R8Uint, &[0; 16], 4, 4).is_err());
}

/// A layer of 8 cameras in rectangular regions, as the layer builder makes.
fn layer_with_regions(w: u32, h: u32) -> Vec<u8> {
    let mut v = gradient(w, h);
    for y in 0..h {
        for x in 0..w {
            let cam = if x < 5 {
                0
            } else {
                1 + ((x / 11 + 3 * (y / 9)) % 8) as u8
            };
            v[((y * w + x) * 4 + 3) as usize] = cam;
        }
    }
    v
}

#[test]
fn camera_maps_lossless_and_spaced() {
    let (w, h) = (64, 64);
    let layer = layer_with_regions(w, h);
    let split = split_layer(&layer, 8).expect("split");
    let bytes = encode_camera_map(&split.camera_map, w, h, 8).expect("encodes");
    let map = decode_camera_map(&bytes, 8).expect("decodes");
    assert_eq!(map.values, split.camera_map, "the lossless map is exact");
    assert!(
        bytes.len() < 4096 / 4,
        "{} bytes for 4096 texels",
        bytes.len()
    );
    // Raw RGBA keeps spaced alpha exactly: the measurement itself is right.
    let spaced = spaced_alpha_layer(&layer, 8).expect("spaced");
    assert_eq!(
        wrong_camera_rate(&split.camera_map, &spaced, 8, None),
        (0, 4096)
    );
    // Through a block format the rate is measured, not assumed: it is a
    // fraction, and a flat (one-camera) map survives exactly.
    let level =
        encode_level(&spaced, w, h, TextureFormat::Bc7Srgb, Default::default()).expect("encodes");
    let back = decode_level(TextureFormat::Bc7Srgb, &level, w, h).expect("decodes");
    let (wrong, total) = wrong_camera_rate(&split.camera_map, &back, 8, None);
    assert_eq!(total, 4096);
    assert!(wrong < total / 4, "{wrong} of {total} wrong");
    let flat: Vec<u8> = gradient(w, h)
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2], 3])
        .collect();
    let flat_map = vec![3u8; (w * h) as usize];
    let spaced = spaced_alpha_layer(&flat, 8).expect("spaced");
    for format in [
        TextureFormat::Bc7Srgb,
        TextureFormat::Etc2Rgba8Srgb,
        TextureFormat::Astc6x6Srgb,
    ] {
        let level = encode_level(&spaced, w, h, format, Default::default()).expect("encodes");
        let back = decode_level(format, &level, w, h).expect("decodes");
        assert_eq!(
            wrong_camera_rate(&flat_map, &back, 8, None).0,
            0,
            "{format:?}"
        );
    }
}
