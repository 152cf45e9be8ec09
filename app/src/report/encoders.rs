//! `fvv bench encoders`: the texture encoders of package export
//! (`fvv-export`) on real layers, and the two camera-map designs.
//!
//! Input: frame 0's top λ = 4 layers of the built-in sample (2 frames,
//! written once to `<out>/sample`) or of a scene folder (`--scene`), at
//! `--uv-size`, through the sequence service. Per format and per design:
//!
//! - **rgb + lossless map**: the colour (alpha set opaque) in the format,
//!   the camera map in `fvv_package::codec::camera_map` (deflate, exact);
//! - **spaced alpha**: the camera index in alpha at levels
//!   `round(i · 255 / cameras)`, decoded to the nearest; formats with alpha.
//!
//! Reported: encode time of one base level (median over the layers, on a
//! pool of `threads`), bits per texel of the colour, PSNR of the decoded
//! colour against the uncompressed layer over the covered texels that have
//! a camera (sRGB-encoded 8-bit values; pooled over the layers), bytes of
//! the colour with its mip chain (linear-light box filter weighted by chart
//! coverage) and of the camera maps, the wrong-camera rate over covered
//! texels (spaced alpha), and the projection to 10 s at 30 fps of 4 layers
//! at 1024² (bytes per texel times 1024² × 4 × 300: the camera-map share
//! is scaled by area, which flatters it a little at small sizes).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;

use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_export::camera::{spaced_alpha_layer, split_layer, wrong_camera_rate};
use fvv_export::metrics::{psnr_from, rgb_squared_error};
use fvv_export::{Effort, EncodeParams, decode_level, encode_level, encode_rgba};
use fvv_package::TextureFormat;
use fvv_package::codec::camera_map::encode_camera_map;

use super::median;
use crate::console::{sample_params, write_sample};

/// Layers per frame measured (the storage target's λ).
pub const LAYERS: usize = 4;
/// Frames, seconds and side of the storage projection.
const PROJECT_FRAMES: f64 = 300.0;
const PROJECT_SIDE: f64 = 1024.0;

/// A format of the bench (all sRGB).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Format {
    /// BC7 (desktop).
    Bc7,
    /// ETC2 RGB (GLES 3 baseline).
    Etc2Rgb,
    /// ETC2 RGBA (EAC alpha).
    Etc2Rgba,
    /// ASTC 4x4.
    Astc4x4,
    /// ASTC 6x6.
    Astc6x6,
    /// ASTC 8x8.
    Astc8x8,
}

impl Format {
    /// Every format.
    pub const ALL: [Format; 6] = [
        Format::Bc7,
        Format::Etc2Rgb,
        Format::Etc2Rgba,
        Format::Astc4x4,
        Format::Astc6x6,
        Format::Astc8x8,
    ];

    /// The package format.
    #[must_use]
    pub fn texture_format(self) -> TextureFormat {
        match self {
            Format::Bc7 => TextureFormat::Bc7Srgb,
            Format::Etc2Rgb => TextureFormat::Etc2Rgb8Srgb,
            Format::Etc2Rgba => TextureFormat::Etc2Rgba8Srgb,
            Format::Astc4x4 => TextureFormat::Astc4x4Srgb,
            Format::Astc6x6 => TextureFormat::Astc6x6Srgb,
            Format::Astc8x8 => TextureFormat::Astc8x8Srgb,
        }
    }

    /// The name in tables and JSON.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Format::Bc7 => "bc7",
            Format::Etc2Rgb => "etc2-rgb",
            Format::Etc2Rgba => "etc2-rgba",
            Format::Astc4x4 => "astc4x4",
            Format::Astc6x6 => "astc6x6",
            Format::Astc8x8 => "astc8x8",
        }
    }

    /// Whether the lossless-map design uses it (ETC2 RGBA would spend 8
    /// bytes per block on an alpha it does not need: ETC2 RGB is its form).
    fn rgb_design(self) -> bool {
        self != Format::Etc2Rgba
    }

    /// Whether it has alpha for the spaced-alpha design.
    fn alpha_design(self) -> bool {
        self != Format::Etc2Rgb
    }
}

/// What `fvv bench encoders` measures.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodersParams {
    /// Atlas side, texels.
    pub uv_size: u32,
    /// Formats.
    pub formats: Vec<Format>,
    /// A scene folder to read instead of the built-in sample.
    pub scene: Option<PathBuf>,
    /// Threads of the encoding pool.
    pub threads: usize,
    /// Encoder effort.
    pub effort: Effort,
}

/// One format in one design.
#[derive(Debug, Clone, Serialize)]
pub struct EncoderRow {
    /// Format name.
    pub format: &'static str,
    /// `rgb+lossless-map` or `spaced-alpha`.
    pub design: &'static str,
    /// Median encode time of one base level, ms.
    pub encode_ms: f64,
    /// `encode_ms` scaled to a 1024² layer by area.
    pub encode_ms_1024: f64,
    /// Bits per texel of the colour format.
    pub bits_per_texel: f64,
    /// PSNR of the decoded colour, pooled over the layers, dB.
    pub psnr_db: f64,
    /// PSNR per layer, dB.
    pub psnr_layers_db: Vec<f64>,
    /// Mean colour bytes per layer with the mip chain.
    pub color_bytes: f64,
    /// Mean lossless camera-map bytes per layer (0 for spaced alpha).
    pub camera_map_bytes: f64,
    /// Share of covered texels whose camera comes back wrong.
    pub wrong_camera_rate: f64,
    /// Covered texels counted for it, all layers.
    pub camera_texels: u64,
    /// Projected MB (10⁶ bytes) for 10 s at 30 fps of 4 layers at 1024².
    pub projected_mb_10s: f64,
}

/// The whole bench.
#[derive(Debug, Clone, Serialize)]
pub struct EncodersReport {
    /// Always "encoders".
    pub bench: &'static str,
    /// The scene measured.
    pub scene: String,
    /// Atlas side.
    pub uv_size: u32,
    /// Layers measured.
    pub layers: usize,
    /// Capture cameras (camera indices 0..=cameras).
    pub cameras: usize,
    /// Threads of the encoding pool.
    pub threads: usize,
    /// Encoder effort.
    pub effort: String,
    /// Covered texels with a camera, per layer.
    pub covered_texels: Vec<usize>,
    /// Mean lossless camera-map bytes per layer, and the raw `r8` bytes.
    pub camera_map_bytes: [f64; 2],
    /// The rows.
    pub rows: Vec<EncoderRow>,
}

/// One layer ready to encode.
struct Layer {
    rgba: Vec<u8>,
    color: Vec<u8>,
    camera_map: Vec<u8>,
    /// Chart texels with a camera: where colour is scored.
    scored: Vec<bool>,
    weights: Vec<f32>,
    map_bytes: usize,
}

/// Layer 0's colour as the encoders get it (RGBA8, alpha 255), written
/// beside the report.
pub const LAYER0_PNG: &str = "layer0.png";

/// Where layer 0 is scored (255: a covered texel with a camera).
pub const LAYER0_SCORED_PNG: &str = "layer0_scored.png";

/// Runs the bench and writes `report.json`, `table.md`, [`LAYER0_PNG`] and
/// [`LAYER0_SCORED_PNG`] to `out`.
pub fn run(p: &EncodersParams, out: &Path) -> Result<EncodersReport> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let scene_dir = match &p.scene {
        Some(s) => s.clone(),
        None => {
            let dir = out.join("sample");
            if !dir.join("scene.json").exists() {
                write_sample(&dir, &sample_params(2, 512, p.uv_size, false))?;
            }
            dir
        }
    };
    let seq = Sequence::open(&scene_dir, SequenceParams::default())
        .with_context(|| format!("opening scene {}", scene_dir.display()))?;
    let size = p.uv_size;
    let stack = seq.layer_stack(0, size, LAYERS)?;
    let grid = seq.grid(size, size)?;
    let cameras = u8::try_from(stack.cameras).context("more than 255 cameras")?;
    let mut layers = Vec::new();
    for img in &stack.layers {
        let rgba = img.as_raw().clone();
        let split = split_layer(&rgba, cameras)?;
        let scored: Vec<bool> = grid
            .covered
            .iter()
            .zip(&split.camera_map)
            .map(|(&c, &m)| c && m != 0)
            .collect();
        let weights = grid
            .covered
            .iter()
            .map(|&c| f32::from(u8::from(c)))
            .collect();
        let map_bytes = encode_camera_map(&split.camera_map, size, size, cameras)?.len();
        layers.push(Layer {
            rgba,
            color: split.color,
            camera_map: split.camera_map,
            scored,
            weights,
            map_bytes,
        });
    }
    // Layer 0 as encoded, and where it is scored, for other encoders.
    if let Some(l) = layers.first() {
        image::RgbaImage::from_raw(size, size, l.color.clone())
            .context("layer 0's size")?
            .save(out.join(LAYER0_PNG))?;
        let mask = l.scored.iter().map(|&s| if s { 255 } else { 0 }).collect();
        image::GrayImage::from_raw(size, size, mask)
            .context("layer 0's size")?
            .save(out.join(LAYER0_SCORED_PNG))?;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(p.threads.max(1))
        .build()?;
    let mut rows = Vec::new();
    for &format in &p.formats {
        for (design, alpha) in [("rgb+lossless-map", false), ("spaced-alpha", true)] {
            if (alpha && !format.alpha_design()) || (!alpha && !format.rgb_design()) {
                continue;
            }
            rows.push(
                pool.install(|| {
                    measure(format, alpha, design, &layers, &grid.covered, cameras, p)
                })?,
            );
        }
    }
    let n = layers.len().max(1) as f64;
    let report = EncodersReport {
        bench: "encoders",
        scene: scene_dir.display().to_string(),
        uv_size: size,
        layers: layers.len(),
        cameras: stack.cameras,
        threads: p.threads.max(1),
        effort: format!("{:?}", p.effort),
        covered_texels: layers
            .iter()
            .map(|l| l.scored.iter().filter(|&&s| s).count())
            .collect(),
        camera_map_bytes: [
            layers.iter().map(|l| l.map_bytes as f64).sum::<f64>() / n,
            f64::from(size) * f64::from(size),
        ],
        rows,
    };
    std::fs::write(out.join("table.md"), table(&report))?;
    super::write_json(&out.join("report.json"), &report)?;
    Ok(report)
}

fn measure(
    format: Format,
    alpha: bool,
    design: &'static str,
    layers: &[Layer],
    covered: &[bool],
    cameras: u8,
    p: &EncodersParams,
) -> Result<EncoderRow> {
    let tf = format.texture_format();
    let size = p.uv_size;
    let (mut ms, mut psnrs) = (Vec::new(), Vec::new());
    let (mut sum, mut count) = (0.0, 0);
    let (mut wrong, mut total) = (0, 0);
    let (mut color_bytes, mut map_bytes) = (0usize, 0usize);
    for layer in layers {
        let input = if alpha {
            spaced_alpha_layer(&layer.rgba, cameras)?
        } else {
            layer.color.clone()
        };
        let t = Instant::now();
        let base = encode_level(&input, size, size, tf, p.effort)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        let back = decode_level(tf, &base, size, size)?;
        let (s, n) = rgb_squared_error(&layer.rgba, &back, Some(&layer.scored));
        psnrs.push(psnr_from(s, n));
        sum += s;
        count += n;
        if alpha {
            let (w, t) = wrong_camera_rate(&layer.camera_map, &back, cameras, Some(covered));
            wrong += w;
            total += t;
        } else {
            map_bytes += layer.map_bytes;
        }
        // The mip tail, encoded for its bytes (the base level is reused).
        let params = EncodeParams {
            effort: p.effort,
            mips: true,
            mip_weights: Some(layer.weights.clone()),
        };
        let tail: usize = if size > 1 {
            let chain = encode_rgba(&input, size, size, tf, &params)?;
            chain.levels.iter().skip(1).map(Vec::len).sum()
        } else {
            0
        };
        color_bytes += base.len() + tail;
    }
    let n = layers.len().max(1) as f64;
    let encode_ms = median(&ms);
    let area = f64::from(size) * f64::from(size);
    let per_layer = (color_bytes + map_bytes) as f64 / n;
    Ok(EncoderRow {
        format: format.name(),
        design,
        encode_ms,
        encode_ms_1024: encode_ms * PROJECT_SIDE * PROJECT_SIDE / area,
        bits_per_texel: tf.bits_per_texel(),
        psnr_db: psnr_from(sum, count),
        psnr_layers_db: psnrs,
        color_bytes: color_bytes as f64 / n,
        camera_map_bytes: map_bytes as f64 / n,
        wrong_camera_rate: if total == 0 {
            0.0
        } else {
            wrong as f64 / total as f64
        },
        camera_texels: total,
        projected_mb_10s: per_layer / area
            * PROJECT_SIDE
            * PROJECT_SIDE
            * LAYERS as f64
            * PROJECT_FRAMES
            / 1e6,
    })
}

/// The report as a markdown table.
#[must_use]
pub fn table(r: &EncodersReport) -> String {
    let mut t = format!(
        "Texture encoders on {}: frame 0, {} layers at {}², {} cameras, {} threads, effort {}. \
         Covered texels with a camera per layer: {:?}. Lossless camera map: {:.0} bytes per layer \
         (raw r8: {:.0}).\n\n",
        r.scene,
        r.layers,
        r.uv_size,
        r.cameras,
        r.threads,
        r.effort,
        r.covered_texels,
        r.camera_map_bytes[0],
        r.camera_map_bytes[1],
    );
    t.push_str(
        "| format | design | encode ms | ms per 1024² | bits/texel | PSNR dB | PSNR per layer | colour bytes/layer (mips) | map bytes/layer | wrong camera | MB per 10 s (4×1024², 30 fps) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for row in &r.rows {
        let layers: Vec<String> = row
            .psnr_layers_db
            .iter()
            .map(|v| format!("{v:.1}"))
            .collect();
        t.push_str(&format!(
            "| {} | {} | {:.1} | {:.1} | {:.2} | {:.2} | {} | {:.0} | {:.0} | {:.4} % | {:.1} |\n",
            row.format,
            row.design,
            row.encode_ms,
            row.encode_ms_1024,
            row.bits_per_texel,
            row.psnr_db,
            layers.join(" / "),
            row.color_bytes,
            row.camera_map_bytes,
            row.wrong_camera_rate * 100.0,
            row.projected_mb_10s,
        ));
    }
    t
}
