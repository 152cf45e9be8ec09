//! A scored propagation run, as `fvv propagate --score` prints it and
//! `fvv bench propagate` tabulates it: the propagation timed apart from
//! building the top layers it reads, and, when asked, scores against the
//! scene's ground truth beside the copy and hard-warp baselines.

use std::collections::BTreeMap;
use std::sync::{Mutex, PoisonError};
use std::time::Instant;

use anyhow::{Result, bail};
use image::RgbaImage;
use serde::Serialize;

use fvv_core::labels::LabelMap;
use fvv_core::propagate::{
    FrameResult, MethodScores, PropagateParams, PropagateRequest, PropagationScores, ScoreRequest,
    propagate, score_propagation,
};
use fvv_core::sequence::{Sequence, SequenceError, TopLayers, UvGrid};

use crate::console::bar;

/// Boundary tolerance of the scores, texels.
pub const BOUNDARY_TOLERANCE: usize = 2;

/// One propagation run: settings, cost, confidence, and scores if asked.
#[derive(Debug, Clone, Serialize)]
pub struct PropagationReport {
    /// The scene, as given.
    pub scene: String,
    /// Frames propagated.
    pub frames: usize,
    /// Side of the atlas the top layers are built at.
    pub uv_size: u32,
    /// Width and height of the label maps.
    pub label_size: [u32; 2],
    /// The preset's name.
    pub preset: String,
    /// Keyframe anchor weight used.
    pub anchor: f32,
    /// Anchor estimated every this many frames.
    pub anchor_every: usize,
    /// Propagation alone, ms per frame.
    pub ms_per_frame: f64,
    /// Building or loading the top layers it read, ms per frame.
    pub layers_ms_per_frame: f64,
    /// Propagation's confidence per frame.
    pub confidence: Vec<f32>,
    /// The mIoU propagation expects of each frame, from its posteriors.
    pub expected_miou: Vec<f32>,
    /// How well the expectation and the confidence predict the measured
    /// mIoU (when scored).
    pub calibration: Option<Calibration>,
    /// Against ground truth, beside the baselines.
    #[serde(flatten)]
    pub scores: Option<PropagationScores>,
}

/// Expected against measured mIoU over the frames that are no keyframes.
#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    /// Frames compared.
    pub frames: usize,
    /// Spearman rank correlation of the expected and the measured mIoU.
    pub spearman_expected: f64,
    /// Spearman rank correlation of the confidence and the measured mIoU.
    pub spearman_confidence: f64,
    /// Largest |expected − measured|.
    pub max_gap: f64,
    /// Mean of expected − measured (above 0: too hopeful).
    pub mean_gap: f64,
}

/// Spearman's rank correlation (ties get their mean rank); 0 when either
/// side is constant or there are fewer than two values.
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    fn ranks(v: &[f64]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        let mut i = 0;
        while i < idx.len() {
            let mut j = i;
            while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
                j += 1;
            }
            for &k in &idx[i..=j] {
                r[k] = (i + j) as f64 / 2.0;
            }
            i = j + 1;
        }
        r
    }
    if a.len() != b.len() || a.len() < 2 {
        return 0.0;
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let mean = (n - 1.0) / 2.0;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        sab += (x - mean) * (y - mean);
        saa += (x - mean) * (x - mean);
        sbb += (y - mean) * (y - mean);
    }
    if saa == 0.0 || sbb == 0.0 {
        0.0
    } else {
        sab / (saa * sbb).sqrt()
    }
}

fn calibration(
    results: &[FrameResult],
    scores: &PropagationScores,
    keyframes: &BTreeMap<usize, LabelMap>,
) -> Calibration {
    let (mut exp, mut conf, mut meas) = (Vec::new(), Vec::new(), Vec::new());
    for s in &scores.ours.per_frame {
        if keyframes.contains_key(&s.frame) {
            continue;
        }
        let Some(r) = results.get(s.frame) else {
            continue;
        };
        exp.push(f64::from(r.expected_miou));
        conf.push(f64::from(r.confidence));
        meas.push(s.miou);
    }
    let gaps: Vec<f64> = exp.iter().zip(&meas).map(|(e, m)| e - m).collect();
    Calibration {
        frames: meas.len(),
        spearman_expected: spearman(&exp, &meas),
        spearman_confidence: spearman(&conf, &meas),
        max_gap: gaps.iter().fold(0.0f64, |a, g| a.max(g.abs())),
        mean_gap: gaps.iter().sum::<f64>() / gaps.len().max(1) as f64,
    }
}

/// Top layers whose loading time is added up, so it can be reported apart.
struct Timed<'a> {
    inner: &'a dyn TopLayers,
    seconds: Mutex<f64>,
}

impl TopLayers for Timed<'_> {
    fn frames(&self) -> usize {
        self.inner.frames()
    }

    fn top_layer(&self, frame: usize, grid: &UvGrid) -> Result<RgbaImage, SequenceError> {
        let t = Instant::now();
        let r = self.inner.top_layer(frame, grid);
        *self.seconds.lock().unwrap_or_else(PoisonError::into_inner) += t.elapsed().as_secs_f64();
        r
    }
}

/// Propagates `keyframes` through every frame of `seq`; with `score`,
/// scores every frame against the scene's `labels_uv`.
pub fn run(
    scene_name: &str,
    seq: &Sequence,
    keyframes: &BTreeMap<usize, LabelMap>,
    preset: &str,
    params: &PropagateParams,
    score: bool,
) -> Result<(Vec<FrameResult>, PropagationReport)> {
    let Some((width, height)) = keyframes.values().next().map(|k| (k.width, k.height)) else {
        bail!("give at least one keyframe");
    };
    if keyframes
        .values()
        .any(|k| k.width != width || k.height != height)
    {
        bail!("keyframe label maps must all be the same size");
    }
    let grid = seq.grid(width, height)?;
    let frames = seq.frames();
    let timed = Timed {
        inner: seq,
        seconds: Mutex::new(0.0),
    };
    let (pb, progress) = bar("propagate");
    let t = Instant::now();
    let results = propagate(
        &PropagateRequest {
            sequence: &timed,
            grid: &grid,
            range: 0..frames,
            keyframes,
            params,
            on_frame: None,
        },
        &progress,
    )?;
    let total = t.elapsed().as_secs_f64();
    pb.finish_and_clear();
    let layers_s = *timed.seconds.lock().unwrap_or_else(PoisonError::into_inner);
    let per_frame = |s: f64| s * 1e3 / frames.max(1) as f64;
    let scores = if score {
        let (pb, progress) = bar("score");
        let labels: Vec<LabelMap> = results.iter().map(|r| r.labels.clone()).collect();
        let truth = |f: usize| seq.scene().load_labels(f).map_err(SequenceError::from);
        let first = keyframes
            .values()
            .next()
            .cloned()
            .unwrap_or_else(|| LabelMap::new(width, height));
        let s = score_propagation(
            &ScoreRequest {
                sequence: seq,
                grid: &grid,
                labels: &labels,
                baseline: &first,
                truth: &truth,
                flow: &params.flow,
                tolerance: BOUNDARY_TOLERANCE,
            },
            &progress,
        )?;
        pb.finish_and_clear();
        Some(s)
    } else {
        None
    };
    let report = PropagationReport {
        scene: scene_name.to_string(),
        frames,
        uv_size: width.max(height),
        label_size: [width, height],
        preset: preset.to_string(),
        anchor: params.anchor,
        anchor_every: params.anchor_every,
        ms_per_frame: per_frame(total - layers_s),
        layers_ms_per_frame: per_frame(layers_s),
        confidence: results.iter().map(|r| r.confidence).collect(),
        expected_miou: results.iter().map(|r| r.expected_miou).collect(),
        calibration: scores.as_ref().map(|s| calibration(&results, s, keyframes)),
        scores,
    };
    Ok((results, report))
}

/// `fvv bench propagate`: every preset on the drifting sample, scored.
#[derive(Debug, Clone, Serialize)]
pub struct PropagationBench {
    /// Frames of the sample.
    pub frames: usize,
    /// Its label size.
    pub uv_size: u32,
    /// One scored run per preset, fastest first.
    pub presets: Vec<PropagationReport>,
}

/// The presets benchmarked, fastest first, with their report names.
pub const PRESETS: [(fvv_core::flow::Preset, &str); 3] = [
    (fvv_core::flow::Preset::Fast, "fast"),
    (fvv_core::flow::Preset::Medium, "medium"),
    (fvv_core::flow::Preset::Accurate, "accurate"),
];

/// Runs `fvv bench propagate`: the built-in sample with tracking drift,
/// its frame 0 ground truth as the only keyframe, every preset scored
/// against the per-frame truth. Writes `table.md`, `report.json` and
/// `plot.png` (ms/frame against last-frame mIoU, one point per preset,
/// the copy baseline as a line) to `out`.
pub fn bench(frames: usize, uv_size: u32, out: &std::path::Path) -> Result<PropagationBench> {
    use anyhow::Context;
    let scene_dir = out.join("sample-proxy");
    // Reuse a sample written by an earlier run only if it is the one asked for.
    let fits = Sequence::open(&scene_dir, Default::default()).is_ok_and(|s| {
        s.frames() == frames
            && s.scene()
                .load_labels(0)
                .ok()
                .flatten()
                .is_some_and(|l| l.width == uv_size)
    });
    if !fits {
        if scene_dir.exists() {
            std::fs::remove_dir_all(&scene_dir)
                .with_context(|| format!("removing the old {}", scene_dir.display()))?;
        }
        crate::console::write_sample(
            &scene_dir,
            &crate::console::sample_params(frames, 512, uv_size, true),
        )?;
    }
    let seq = Sequence::open(&scene_dir, Default::default())?;
    let Some(key) = seq.scene().load_labels(0)? else {
        bail!("the sample has no labels_uv");
    };
    fvv_core::labels::write_label_png(&out.join("keyframe_0000.png"), &key)?;
    let keyframes = BTreeMap::from([(0, key)]);
    let mut presets = Vec::new();
    for (preset, name) in PRESETS {
        let params = PropagateParams::preset(preset);
        let (_, report) = run(
            &scene_dir.display().to_string(),
            &seq,
            &keyframes,
            name,
            &params,
            true,
        )?;
        presets.push(report);
    }
    let bench = PropagationBench {
        frames,
        uv_size,
        presets,
    };
    std::fs::write(out.join("table.md"), table(&bench))?;
    super::plot::scatter(&plot_spec(&bench), 640, 400)?.save(out.join("plot.png"))?;
    super::write_json(&out.join("report.json"), &bench)?;
    Ok(bench)
}

/// Picks one method's scores out of a run's.
type Pick = fn(&PropagationScores) -> &MethodScores;

/// A run's last-frame mIoU and boundary F for one method (NaN unscored).
fn last(r: &PropagationReport, pick: Pick) -> (f64, f64) {
    r.scores
        .as_ref()
        .and_then(|s| pick(s).last_frame.as_ref())
        .map_or((f64::NAN, f64::NAN), |l| (l.miou, l.boundary_f))
}

/// The bench as markdown: per preset the last frame's scores beside the
/// baselines, then IoU per material.
#[must_use]
pub fn table(b: &PropagationBench) -> String {
    let mut t = String::from(
        "| preset | ms/frame | last-frame mIoU | last-frame boundary F | copy mIoU | copy boundary F | hard-warp mIoU | hard-warp boundary F |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in &b.presets {
        let (o, c, h) = (
            last(r, |s| &s.ours),
            last(r, |s| &s.copy),
            last(r, |s| &s.hard_warp),
        );
        t.push_str(&format!(
            "| {} | {:.1} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} |\n",
            r.preset, r.ms_per_frame, o.0, o.1, c.0, c.1, h.0, h.1
        ));
    }
    let per_material = |r: &PropagationReport, pick: Pick| {
        r.scores
            .as_ref()
            .and_then(|s| pick(s).last_frame.clone())
            .map(|l| l.per_material)
            .unwrap_or_default()
    };
    let Some(first) = b.presets.first() else {
        return t;
    };
    let ids: Vec<u8> = per_material(first, |s| &s.ours).into_keys().collect();
    t.push_str(&format!(
        "\nLast-frame IoU per material id:\n\n| preset | method | {} |\n|---|---|{}\n",
        ids.iter()
            .map(u8::to_string)
            .collect::<Vec<_>>()
            .join(" | "),
        "---|".repeat(ids.len())
    ));
    for r in &b.presets {
        let methods: [(&str, Pick); 2] = [("ours", |s| &s.ours), ("copy", |s| &s.copy)];
        for (name, pick) in methods {
            let m = per_material(r, pick);
            let cells: Vec<String> = ids
                .iter()
                .map(|id| m.get(id).map_or("–".into(), |v| format!("{v:.4}")))
                .collect();
            t.push_str(&format!(
                "| {} | {name} | {} |\n",
                r.preset,
                cells.join(" | ")
            ));
        }
    }
    t
}

fn plot_spec(b: &PropagationBench) -> super::plot::Scatter {
    use super::plot::{Baseline, Point, Scatter};
    Scatter {
        title: format!(
            "Propagation on the drifting sample, {} frames at {}²",
            b.frames, b.uv_size
        ),
        x_label: "propagation ms/frame".into(),
        y_label: "last-frame mIoU".into(),
        points: b
            .presets
            .iter()
            .map(|r| Point {
                label: r.preset.clone(),
                x: r.ms_per_frame,
                y: last(r, |s| &s.ours).0,
            })
            .collect(),
        baselines: b
            .presets
            .first()
            .map(|r| Baseline {
                label: "copy frame 0".into(),
                y: last(r, |s| &s.copy).0,
            })
            .into_iter()
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::spearman;

    #[test]
    fn spearman_ranks_and_ties() {
        assert!((spearman(&[1.0, 2.0, 3.0], &[10.0, 20.0, 30.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        // Monotone but not linear: still 1.
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[1.0, 8.0, 27.0, 1000.0]) - 1.0).abs() < 1e-12);
        assert_eq!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]), 0.0);
        // Ties take the mean rank: ranks (0.5, 0.5, 2) against (0, 1, 2).
        let r = spearman(&[1.0, 1.0, 2.0], &[1.0, 2.0, 3.0]);
        assert!((r - 0.866_025_403_784_438_6).abs() < 1e-9, "{r}");
    }
}
