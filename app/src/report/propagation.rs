//! A scored propagation run, as `fvv propagate --score` prints it and
//! `fvv bench propagate` tabulates it: the propagation timed apart from
//! building the top layers it reads, and, when asked, scores against the
//! scene's ground truth beside the copy and hard-warp baselines.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::{Mutex, PoisonError};
use std::time::Instant;

use anyhow::{Context, Result, bail};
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

/// Top layers whose loading time is added up, so it can be reported
/// apart; with `top_out`, each frame's top layer is also written there the
/// first time propagation reads it, timed apart again so neither the
/// propagation's nor the layers' time includes the writing.
struct Timed<'a> {
    inner: &'a dyn TopLayers,
    seconds: Mutex<f64>,
    top_out: Option<TopOut<'a>>,
}

/// Where [`Timed`] writes the top layers, and what it wrote.
struct TopOut<'a> {
    dir: &'a Path,
    written: Mutex<BTreeSet<usize>>,
    seconds: Mutex<f64>,
    /// The first write that failed; propagation goes on, the run reports it.
    error: Mutex<Option<anyhow::Error>>,
}

impl TopOut<'_> {
    /// Writes frame `frame`'s top layer unless it was written already.
    fn write(&self, frame: usize, img: &RgbaImage) {
        if !lock(&self.written).insert(frame) {
            return;
        }
        let t = Instant::now();
        if let Err(e) = write_top_layer(self.dir, frame, img) {
            lock(&self.error).get_or_insert(e);
        }
        *lock(&self.seconds) += t.elapsed().as_secs_f64();
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Writes a top layer as `frame_NNNN.png` (RGBA8, the camera map in alpha:
/// 0 = no data, else camera index + 1).
fn write_top_layer(dir: &Path, frame: usize, img: &RgbaImage) -> Result<()> {
    let path = dir.join(format!("frame_{frame:04}.png"));
    img.save(&path)
        .with_context(|| format!("writing the top layer {}", path.display()))
}

impl TopLayers for Timed<'_> {
    fn frames(&self) -> usize {
        self.inner.frames()
    }

    fn top_layer(&self, frame: usize, grid: &UvGrid) -> Result<RgbaImage, SequenceError> {
        let t = Instant::now();
        let r = self.inner.top_layer(frame, grid);
        *lock(&self.seconds) += t.elapsed().as_secs_f64();
        if let (Some(out), Ok(img)) = (&self.top_out, &r) {
            out.write(frame, img);
        }
        r
    }
}

/// Propagates `keyframes` through every frame of `seq`; with `score`,
/// scores every frame against the scene's `labels_uv`; with `top_out`,
/// writes there the top layers the propagation read (`frame_NNNN.png`,
/// RGBA8 as [`TopLayers::top_layer`] gives them).
pub fn run(
    scene_name: &str,
    seq: &Sequence,
    keyframes: &BTreeMap<usize, LabelMap>,
    preset: &str,
    params: &PropagateParams,
    score: bool,
    top_out: Option<&Path>,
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
    if let Some(dir) = top_out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let timed = Timed {
        inner: seq,
        seconds: Mutex::new(0.0),
        top_out: top_out.map(|dir| TopOut {
            dir,
            written: Mutex::new(BTreeSet::new()),
            seconds: Mutex::new(0.0),
            error: Mutex::new(None),
        }),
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
    let mut total = t.elapsed().as_secs_f64();
    pb.finish_and_clear();
    let layers_s = *lock(&timed.seconds);
    if let Some(out) = &timed.top_out {
        total -= *lock(&out.seconds);
        if let Some(e) = lock(&out.error).take() {
            return Err(e);
        }
        // Every frame is read by a propagation over all of them; should one
        // not be, its top layer is still what the run would have read.
        let missing: Vec<usize> = (0..frames)
            .filter(|f| !lock(&out.written).contains(f))
            .collect();
        for f in missing {
            write_top_layer(out.dir, f, &seq.top_layer(f, &grid)?)?;
        }
    }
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

/// `fvv score`: a folder of label maps scored against a scene's truth
/// exactly as `fvv propagate --score` scores its own.
#[derive(Debug, Clone, Serialize)]
pub struct FolderScores {
    /// The scene, as given.
    pub scene: String,
    /// The folder scored, as given.
    pub labels: String,
    /// Frames scored (every frame of the scene).
    pub frames: usize,
    /// Boundary tolerance of the boundary F, texels.
    pub boundary_tolerance: usize,
    /// Last frame, mean and per frame, as each method of `fvv propagate --score`.
    pub scores: MethodScores,
}

/// Scores `labels/frame_NNNN.png` (palette indices) for every frame of the
/// scene at `scene_path` against its `labels_uv`; a missing or unreadable
/// map is an error naming its file.
pub fn score_folder(scene_path: &Path, labels: &Path) -> Result<FolderScores> {
    let scene = fvv_core::scene::Scene::open(scene_path)
        .with_context(|| format!("opening scene {}", scene_path.display()))?;
    let frames = scene.frames();
    let (pb, progress) = bar("score");
    progress.start(frames);
    let mut per_frame = Vec::with_capacity(frames);
    for f in 0..frames {
        let path = labels.join(format!("frame_{f:04}.png"));
        if !path.is_file() {
            bail!(
                "{}: no label map for frame {f} (every frame of the scene's {frames} is scored)",
                path.display()
            );
        }
        let map = fvv_core::labels::read_label_png(&path)
            .with_context(|| format!("reading the labels of frame {f}"))?;
        let truth = scene
            .load_labels(f)
            .with_context(|| format!("reading the ground truth of frame {f}"))?;
        let s = fvv_core::propagate::score_frame(f, &map, truth.as_ref(), BOUNDARY_TOLERANCE)
            .with_context(|| format!("scoring {}", path.display()))?;
        per_frame.push((f, s));
        progress.advance();
    }
    pb.finish_and_clear();
    Ok(FolderScores {
        scene: scene_path.display().to_string(),
        labels: labels.display().to_string(),
        frames,
        boundary_tolerance: BOUNDARY_TOLERANCE,
        scores: MethodScores::of(&per_frame),
    })
}

/// `fvv bench propagate`: every preset on the drifting sample, scored.
#[derive(Debug, Clone, Serialize)]
pub struct PropagationBench {
    /// Frames of the sample.
    pub frames: usize,
    /// Its label size.
    pub uv_size: u32,
    /// Scale of the sample's drift (1 = the built-in slide).
    pub drift: f32,
    /// Degrees the sample's figure turns over the sequence under the light.
    pub turn_degrees: f32,
    /// One scored run per preset, fastest first.
    pub presets: Vec<PropagationReport>,
}

/// What the bench asks of its sample; written beside it as JSON, so a
/// sample written by an earlier run with other settings is not reused.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct BenchSample {
    /// Frames.
    pub frames: usize,
    /// Camera image size.
    pub image_size: u32,
    /// Label map size.
    pub uv_size: u32,
    /// Drift scale of the proxy.
    pub drift: f32,
    /// Turn over the sequence, degrees.
    pub turn_degrees: f32,
}

impl BenchSample {
    /// The sample's parameters: always the sliding proxy.
    #[must_use]
    pub fn params(&self) -> fvv_samples::SampleParams {
        fvv_samples::SampleParams {
            drift: self.drift,
            turn_degrees: self.turn_degrees,
            ..crate::console::sample_params(self.frames, self.image_size, self.uv_size, true)
        }
    }

    /// Whether `dir` holds a complete sample written with these settings
    /// (its settings file, `settings`, is written last).
    fn written_in(&self, dir: &Path, settings: &Path) -> bool {
        let same = std::fs::read(settings)
            .ok()
            .and_then(|b| serde_json::from_slice::<Self>(&b).ok())
            .is_some_and(|s| s == *self);
        same && Sequence::open(dir, Default::default()).is_ok_and(|s| {
            s.frames() == self.frames
                && s.scene()
                    .load_labels(0)
                    .ok()
                    .flatten()
                    .is_some_and(|l| l.width == self.uv_size)
        })
    }
}

/// The preset `fvv propagate` uses unless told otherwise.
pub const DEFAULT_PRESET: &str = "medium";

/// The presets benchmarked, fastest first, with their report names.
pub const PRESETS: [(fvv_core::flow::Preset, &str); 3] = [
    (fvv_core::flow::Preset::Fast, "fast"),
    (fvv_core::flow::Preset::Medium, "medium"),
    (fvv_core::flow::Preset::Accurate, "accurate"),
];

/// Runs `fvv bench propagate`: the built-in sample with tracking drift
/// (`sample`: its frames, sizes, drift scale and turn), its frame 0 ground
/// truth as the only keyframe, every preset scored against the per-frame
/// truth. Writes `table.md`, `report.json` and `plot.png` (ms/frame
/// against last-frame mIoU, one point per preset, the copy baseline as a
/// line) to `out`, and the sample to `out/sample-proxy` with its settings
/// in `out/sample-proxy.json`.
pub fn bench(sample: &BenchSample, out: &Path) -> Result<PropagationBench> {
    let scene_dir = out.join("sample-proxy");
    let settings = out.join("sample-proxy.json");
    // Reuse a sample written by an earlier run only if it is the one asked for.
    if !sample.written_in(&scene_dir, &settings) {
        for stale in [&settings, &scene_dir] {
            if stale.is_dir() {
                std::fs::remove_dir_all(stale)
            } else if stale.exists() {
                std::fs::remove_file(stale)
            } else {
                Ok(())
            }
            .with_context(|| format!("removing the old {}", stale.display()))?;
        }
        crate::console::write_sample(&scene_dir, &sample.params())?;
        super::write_json(&settings, sample)?;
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
            None,
        )?;
        presets.push(report);
    }
    let bench = PropagationBench {
        frames: sample.frames,
        uv_size: sample.uv_size,
        drift: sample.drift,
        turn_degrees: sample.turn_degrees,
        presets,
    };
    std::fs::write(out.join("table.md"), table(&bench))?;
    super::plot::scatter(&plot_spec(&bench), 640, 400)?.save(out.join("plot.png"))?;
    super::write_json(&out.join("report.json"), &bench)?;
    Ok(bench)
}

/// Picks one method's scores out of a run's.
pub type Pick = fn(&PropagationScores) -> &MethodScores;

/// A run's last-frame mIoU and boundary F for one method (NaN unscored).
pub fn last(r: &PropagationReport, pick: Pick) -> (f64, f64) {
    r.scores
        .as_ref()
        .and_then(|s| pick(s).last_frame.as_ref())
        .map_or((f64::NAN, f64::NAN), |l| (l.miou, l.boundary_f))
}

/// The bench as markdown: per preset the last frame's scores beside the
/// baselines, then IoU per material.
#[must_use]
pub fn table(b: &PropagationBench) -> String {
    let mut t = format!("{}\n\n", title(b));
    t.push_str(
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

/// What the bench ran on, for the table and the plot: the sample's
/// frames and size, and its drift and turn where they are not the defaults'.
#[must_use]
pub fn title(b: &PropagationBench) -> String {
    let mut t = format!(
        "Propagation on the drifting sample, {} frames at {}²",
        b.frames, b.uv_size
    );
    if b.drift != 1.0 {
        t.push_str(&format!(", drift ×{}", b.drift));
    }
    if b.turn_degrees != 0.0 {
        t.push_str(&format!(", turning {}°", b.turn_degrees));
    }
    t
}

fn plot_spec(b: &PropagationBench) -> super::plot::Scatter {
    use super::plot::{Baseline, Point, Scatter, pareto_front};
    let points: Vec<Point> = b
        .presets
        .iter()
        .map(|r| Point {
            label: r.preset.clone(),
            x: r.ms_per_frame,
            y: last(r, |s| &s.ours).0,
        })
        .collect();
    Scatter {
        title: title(b),
        x_label: "propagation ms/frame".into(),
        y_label: "last-frame mIoU".into(),
        fronts: vec![pareto_front(&points, true)],
        default: b.presets.iter().position(|r| r.preset == DEFAULT_PRESET),
        points,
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
