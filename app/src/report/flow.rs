//! `fvv bench flow`: accuracy and speed of the DIS presets on a realistic
//! texture with exactly known motion.
//!
//! The texture is the top layer of the built-in sample (frame 0). Image `b`
//! is that texture under a slowly varying gain and offset; image `a` samples
//! it (bilinearly) at p + d(p) for a smooth synthetic field d of 0 to 6
//! texels, so texel p of `a` is exactly at p + d(p) in `b` — the flow
//! convention of `fvv_core::flow`. Both get mild noise and are quantised to
//! 8 bits, and the flow runs on those 8-bit values, as OpenCV's does.
//!
//! As between two frames of a UV atlas, the charts stay put and the texture
//! slides inside them: texels outside the charts (alpha 0) are invalid and
//! black in both images, and so are the texels of `a` whose source lies
//! outside a chart (new content entering at a chart edge).
//!
//! The files it writes (`a.png`, `b.png`, `mask.png` (where `a` has data
//! and the EPE is scored), `mask_b.png`, `truth.flo`,
//! `ours_<preset>.flo`, `report.json`) are what `scripts/opencv_dis.py`
//! reads to run OpenCV's DIS on the same pair.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use image::GrayImage;
use serde::Serialize;

use fvv_core::flow::{Flow, FlowParams, Gray, Preset, dis_flow, endpoint_error, gray_from_rgba};
use fvv_core::rng::Rng;
use fvv_core::sequence::{Sequence, SequenceParams};

use super::{median, write_json};
use crate::console::{sample_params, write_sample};

/// The presets timed, with the names used in file names and the report.
const PRESETS: [(Preset, &str); 4] = [
    (Preset::UltraFast, "ultrafast"),
    (Preset::Fast, "fast"),
    (Preset::Medium, "medium"),
    (Preset::Accurate, "accurate"),
];

/// Standard deviation of the added noise, in 8-bit code values.
const NOISE_SIGMA: f32 = 1.0;

/// The true displacement at texel (x, y) of a `size`² image: low-frequency
/// sines (at most two cycles across the image), 0 to about 6 texels long.
fn truth_at(x: f32, y: f32, size: f32) -> [f32; 2] {
    use std::f32::consts::TAU;
    let (u, v) = (x / size, y / size);
    let dx =
        1.0 + 2.5 * (TAU * (0.9 * u + 0.3 * v) + 0.4).sin() + 1.2 * (TAU * 1.7 * v + 1.1).sin();
    let dy =
        -0.5 + 2.0 * (TAU * (0.6 * u - 1.1 * v) + 0.2).cos() + 1.0 * (TAU * 1.3 * u + 2.0).sin();
    // Scaled so that the longest displacement is 6.0 texels.
    [1.25 * dx, 1.25 * dy]
}

/// The lighting of `b` at (x, y): gain and offset (offset in [0, 1] units),
/// each under one cycle across the image.
fn lighting_at(x: f32, y: f32, size: f32) -> (f32, f32) {
    use std::f32::consts::TAU;
    let (u, v) = (x / size, y / size);
    let gain = 1.0 + 0.15 * (TAU * (0.7 * u + 0.4 * v) + 0.3).sin();
    let offset = 0.04 * (TAU * (0.5 * u - 0.8 * v) + 1.0).cos();
    (gain, offset)
}

/// Bilinear sample of `g` at (x, y) if the position lies inside and all four
/// taps are valid.
fn sample_valid(g: &Gray, valid: &[bool], x: f32, y: f32) -> Option<f32> {
    let (w, h) = (g.width as usize, g.height as usize);
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32) {
        return None;
    }
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let at = |xx: usize, yy: usize| {
        let i = yy * w + xx;
        valid.get(i).copied().unwrap_or(false).then(|| g.data[i])
    };
    let (p00, p10, p01, p11) = (at(x0, y0)?, at(x1, y0)?, at(x0, y1)?, at(x1, y1)?);
    let top = p00 + fx * (p10 - p00);
    let bot = p01 + fx * (p11 - p01);
    Some(top + fy * (bot - top))
}

fn quantise(v: f32) -> u8 {
    (v * 255.0).round().clamp(0.0, 255.0) as u8
}

/// Writes a flow in the Middlebury `.flo` format: the magic float 202021.25
/// ("PIEH" in little-endian bytes), width and height as i32, then u, v as
/// f32 per texel, row by row (what OpenCV's `readOpticalFlow` reads).
pub fn write_flo(path: &Path, width: u32, height: u32, uv: &[[f32; 2]]) -> Result<()> {
    if uv.len() != width as usize * height as usize {
        bail!(
            "{}: {} flow vectors for {width}x{height}",
            path.display(),
            uv.len()
        );
    }
    let mut buf = Vec::with_capacity(12 + uv.len() * 8);
    buf.extend_from_slice(b"PIEH");
    buf.extend_from_slice(&i32::try_from(width)?.to_le_bytes());
    buf.extend_from_slice(&i32::try_from(height)?.to_le_bytes());
    for d in uv {
        buf.extend_from_slice(&d[0].to_le_bytes());
        buf.extend_from_slice(&d[1].to_le_bytes());
    }
    let mut f =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    f.write_all(&buf)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn write_gray(path: &Path, size: u32, data: Vec<u8>) -> Result<()> {
    let Some(img) = GrayImage::from_raw(size, size, data) else {
        bail!("{}: buffer does not match {size}²", path.display());
    };
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))
}

/// Mean EPE and the share of texels off by more than one texel, over `mask`.
fn score(flow: &Flow, truth: &Flow, mask: &[bool]) -> Result<FlowError> {
    let mean = endpoint_error(flow, truth, Some(mask))?;
    let (mut over, mut n) = (0usize, 0usize);
    for ((p, q), &m) in flow.uv.iter().zip(&truth.uv).zip(mask) {
        if m {
            n += 1;
            if (p[0] - q[0]).hypot(p[1] - q[1]) > 1.0 {
                over += 1;
            }
        }
    }
    Ok(FlowError {
        epe_mean: mean,
        share_epe_over_1: over as f64 / n.max(1) as f64,
    })
}

/// The benchmark pair: 8-bit images, where `a` has data, the true flow.
struct Pair {
    a8: Vec<u8>,
    b8: Vec<u8>,
    mask: Vec<bool>,
    truth: Vec<[f32; 2]>,
}

/// Builds the pair from a square texture (values in [0, 1]) and its mask.
fn make_pair(tex: &Gray, tex_valid: &[bool]) -> Pair {
    let size = tex.width as usize;
    let sf = size as f32;
    let n = size * tex.height as usize;
    // Seeded with the raw state, so every run benchmarks the same pair.
    let mut noise = Rng::from_state(0x5eed_f10e);
    let mut pair = Pair {
        a8: Vec::with_capacity(n),
        b8: Vec::with_capacity(n),
        mask: Vec::with_capacity(n),
        truth: Vec::with_capacity(n),
    };
    for (i, (&t, &valid)) in tex.data.iter().zip(tex_valid).enumerate() {
        let (x, y) = ((i % size) as f32, (i / size) as f32);
        let d = truth_at(x, y, sf);
        let (gain, offset) = lighting_at(x, y, sf);
        // The charts do not move in UV space, only the texture inside them:
        // `a` has data where the atlas does and the source texel exists.
        let src = sample_valid(tex, tex_valid, x + d[0], y + d[1]).filter(|_| valid);
        let (na, nb) = (noise.gauss(), noise.gauss());
        // Texels without data stay black, as in the layer PNGs.
        pair.a8
            .push(src.map_or(0, |v| quantise(v + NOISE_SIGMA / 255.0 * na)));
        pair.b8.push(if valid {
            quantise(gain * t + offset + NOISE_SIGMA / 255.0 * nb)
        } else {
            0
        });
        pair.mask.push(src.is_some());
        pair.truth.push(d);
    }
    pair
}

/// The true motion's size over the scored texels.
#[derive(Debug, Clone, Serialize)]
pub struct Magnitudes {
    /// Mean length, texels.
    pub mean_magnitude: f64,
    /// Longest, texels.
    pub max_magnitude: f32,
}

/// Endpoint error of one flow.
#[derive(Debug, Clone, Serialize)]
pub struct FlowError {
    /// Mean endpoint error over the scored texels.
    pub epe_mean: f64,
    /// Share of scored texels off by more than one texel.
    pub share_epe_over_1: f64,
}

/// One preset's time and error.
#[derive(Debug, Clone, Serialize)]
pub struct PresetRow {
    /// The preset's name.
    pub preset: &'static str,
    /// Median of the timed runs, ms.
    pub ms_median: f64,
    /// Every timed run, ms.
    pub ms_runs: Vec<f64>,
    /// Its error.
    #[serde(flatten)]
    pub error: FlowError,
    /// The flow file written beside the report.
    pub flo: String,
}

/// `report.json` of `fvv bench flow` (what `scripts/opencv_dis.py` reads).
#[derive(Debug, Clone, Serialize)]
pub struct FlowReport {
    /// Always "flow".
    pub bench: &'static str,
    /// Side of the texture.
    pub uv_size: u32,
    /// The sample frame the texture comes from.
    pub frame: usize,
    /// Timed runs per preset.
    pub runs: usize,
    /// Threads of the pool.
    pub threads: usize,
    /// Texels scored.
    pub valid_texels: usize,
    /// Their share of the texture.
    pub valid_share: f64,
    /// The true motion.
    pub truth: Magnitudes,
    /// Noise added to both images, code values.
    pub noise_sigma_code_values: f32,
    /// How `b` is lit.
    pub lighting: &'static str,
    /// Which masks are used.
    pub masks: &'static str,
    /// The error of no motion at all.
    pub zero_flow: FlowError,
    /// Each preset.
    pub presets: Vec<PresetRow>,
}

/// Runs `fvv bench flow`: writes the pair, the truth, our flows and
/// `report.json` to `out`, and returns the report.
pub fn run(uv_size: u32, runs: usize, out: &Path) -> Result<FlowReport> {
    let runs = runs.max(1);
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let scene_dir = out.join("sample");
    if !scene_dir.join("scene.json").exists() {
        write_sample(&scene_dir, &sample_params(1, 512, uv_size, false))?;
    }
    let seq = Sequence::open(&scene_dir, SequenceParams::default())
        .with_context(|| format!("opening scene {}", scene_dir.display()))?;
    let top = seq.top_layer_at(0, uv_size)?;
    let (tex, tex_valid) = gray_from_rgba(&top);
    let (size, n) = (uv_size, uv_size as usize * uv_size as usize);

    let Pair {
        a8,
        b8,
        mask,
        truth,
    } = make_pair(&tex, &tex_valid);
    let to_gray = |v: &[u8]| Gray {
        width: size,
        height: size,
        data: v.iter().map(|&c| f32::from(c) / 255.0).collect(),
    };
    let (a, b) = (to_gray(&a8), to_gray(&b8));
    let valid_texels = mask.iter().filter(|&&m| m).count();
    if valid_texels == 0 {
        bail!("the sample's top layer has no texel to measure on");
    }
    let truth = Flow {
        width: size,
        height: size,
        uv: truth,
        confidence: vec![1.0; n],
    };
    write_gray(&out.join("a.png"), size, a8)?;
    write_gray(&out.join("b.png"), size, b8)?;
    write_gray(
        &out.join("mask.png"),
        size,
        mask.iter().map(|&m| if m { 255 } else { 0 }).collect(),
    )?;
    write_gray(
        &out.join("mask_b.png"),
        size,
        tex_valid.iter().map(|&m| if m { 255 } else { 0 }).collect(),
    )?;
    write_flo(&out.join("truth.flo"), size, size, &truth.uv)?;

    let mags: Vec<f32> = truth
        .uv
        .iter()
        .zip(&mask)
        .filter(|(_, m)| **m)
        .map(|(d, _)| d[0].hypot(d[1]))
        .collect();
    let zero = Flow {
        uv: vec![[0.0; 2]; n],
        ..truth.clone()
    };
    let zero_flow = score(&zero, &truth, &mask)?;

    let mut presets = Vec::new();
    for (preset, name) in PRESETS {
        let params = FlowParams::preset(preset);
        // The first run warms caches and the thread pool; it is not timed.
        let flow = dis_flow(&a, &mask, &b, &tex_valid, &params)?;
        let mut ms = Vec::with_capacity(runs);
        for _ in 0..runs {
            let t = Instant::now();
            let f = dis_flow(&a, &mask, &b, &tex_valid, &params)?;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(f);
        }
        let file = format!("ours_{name}.flo");
        write_flo(&out.join(&file), size, size, &flow.uv)?;
        presets.push(PresetRow {
            preset: name,
            ms_median: median(&ms),
            ms_runs: ms,
            error: score(&flow, &truth, &mask)?,
            flo: file,
        });
    }
    let report = FlowReport {
        bench: "flow",
        uv_size: size,
        frame: 0,
        runs,
        threads: rayon::current_num_threads(),
        valid_texels,
        valid_share: valid_texels as f64 / n as f64,
        truth: Magnitudes {
            mean_magnitude: mags.iter().map(|&m| f64::from(m)).sum::<f64>()
                / mags.len().max(1) as f64,
            max_magnitude: mags.iter().copied().fold(0.0f32, f32::max),
        },
        noise_sigma_code_values: NOISE_SIGMA,
        lighting: "b = gain·texture + offset, gain 0.85..1.15, offset ±0.04 (±10 code values), each under one cycle across the image; noise on both",
        masks: "ours: a_valid = mask.png, b_valid = mask_b.png (the texture's alpha > 0); EPE over mask.png; texels outside a mask are 0",
        zero_flow,
        presets,
    };
    write_json(&out.join("report.json"), &report)?;
    Ok(report)
}

/// The report as a markdown table for people.
pub fn print(report: &FlowReport, out: &Path) {
    println!(
        "DIS flow at {}², {} valid texels, true motion mean {:.2} max {:.2} texels, {} threads, median of {} runs\n",
        report.uv_size,
        report.valid_texels,
        report.truth.mean_magnitude,
        report.truth.max_magnitude,
        report.threads,
        report.runs,
    );
    println!("| preset | ms | EPE mean (texels) | share EPE > 1 |");
    println!("|---|---|---|---|");
    println!(
        "| zero flow | – | {:.3} | {:.1}% |",
        report.zero_flow.epe_mean,
        100.0 * report.zero_flow.share_epe_over_1
    );
    for r in &report.presets {
        println!(
            "| {} | {:.1} | {:.3} | {:.1}% |",
            r.preset,
            r.ms_median,
            r.error.epe_mean,
            100.0 * r.error.share_epe_over_1,
        );
    }
    println!("\nwrote {}", out.display());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flo_file_layout() {
        let dir = tempfile::tempdir().expect("temporary folder");
        let path = dir.path().join("t.flo");
        write_flo(&path, 3, 2, &[[1.0, -2.0]; 6]).expect("written");
        let bytes = std::fs::read(&path).expect("read back");
        assert_eq!(bytes.len(), 12 + 6 * 8);
        assert_eq!(&bytes[..4], b"PIEH");
        assert_eq!(
            f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]),
            202021.25
        );
        assert_eq!(
            i32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]),
            3
        );
        assert_eq!(
            i32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]),
            2
        );
        assert_eq!(
            f32::from_le_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]),
            1.0
        );
        assert_eq!(
            f32::from_le_bytes([bytes[24], bytes[25], bytes[26], bytes[27]]),
            -2.0
        );
        assert!(write_flo(&path, 3, 3, &[[0.0; 2]; 6]).is_err());
    }

    #[test]
    fn pair_follows_the_flow_convention() {
        // A smooth texture with a hole and an invalid border band.
        let size = 96u32;
        let n = (size * size) as usize;
        let tex = Gray {
            width: size,
            height: size,
            data: (0..n)
                .map(|i| {
                    let (x, y) = ((i % 96) as f32, (i / 96) as f32);
                    0.5 + 0.3 * (0.21 * x + 0.1 * y).sin() * (0.17 * y - 0.05 * x).cos()
                })
                .collect(),
        };
        let valid: Vec<bool> = (0..n)
            .map(|i| {
                let (x, y) = (i % 96, i / 96);
                x > 4 && !(30..40).contains(&x) || y > 60
            })
            .collect();
        let p = make_pair(&tex, &valid);
        let truth = Flow {
            width: size,
            height: size,
            uv: p.truth.clone(),
            confidence: vec![1.0; n],
        };
        // out(p) = tex(p + truth(p)): what `a` must be where it has data.
        let moved = fvv_core::flow::warp(&tex, &truth).expect("sizes agree");
        let mut scored = 0;
        // Noise of one code value and rounding: within 5 code values.
        let tol = 5.0 / 255.0;
        for (i, &v) in valid.iter().enumerate() {
            if p.mask[i] {
                assert!(v, "texel {i} scored outside the charts");
                assert!(
                    (f32::from(p.a8[i]) / 255.0 - moved.data[i]).abs() < tol,
                    "texel {i}"
                );
                scored += 1;
            } else {
                assert_eq!(p.a8[i], 0);
            }
            if v {
                let (x, y) = ((i % 96) as f32, (i / 96) as f32);
                let (g, o) = lighting_at(x, y, 96.0);
                assert!((f32::from(p.b8[i]) / 255.0 - (g * tex.data[i] + o)).abs() < tol);
            } else {
                assert_eq!(p.b8[i], 0);
            }
        }
        // Most valid texels keep their data; those near the holes lose it.
        let n_valid = valid.iter().filter(|&&v| v).count();
        assert!(
            scored > n_valid * 3 / 4 && scored < n_valid,
            "{scored} of {n_valid}"
        );
    }

    #[test]
    fn truth_is_smooth_and_a_few_texels_long() {
        let mut max = 0.0f32;
        let mut min = f32::MAX;
        for y in (0..1024).step_by(8) {
            for x in (0..1024).step_by(8) {
                let (xf, yf) = (x as f32, y as f32);
                let d = truth_at(xf, yf, 1024.0);
                let m = d[0].hypot(d[1]);
                (max, min) = (max.max(m), min.min(m));
                // Neighbouring texels move alike (under 0.05 texel apart).
                let e = truth_at(xf + 1.0, yf + 1.0, 1024.0);
                assert!((d[0] - e[0]).hypot(d[1] - e[1]) < 0.05);
            }
        }
        assert!(max > 5.0 && max < 7.0 && min < 1.0, "{min}..{max}");
    }
}
