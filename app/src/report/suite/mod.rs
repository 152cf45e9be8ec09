//! `fvv bench` with no stage named: every stage on the built-in sample at
//! two UV sizes, in one report folder.
//!
//! Each stage runs its own bench (the sections `fvv bench layers`, `render`,
//! `views`, `propagate`, `flow`, `filters` and `encoders` print alone),
//! writing its detailed files into `<out>/stages/<stage>-<size>/`. The suite then
//! reduces every setting it measured to one [`Row`]: a cost (run time, or
//! bytes where λ is the setting), an error and whether it is the default;
//! marks each stage's Pareto front; times the peers the machine has
//! (OpenCV's DIS flow and GaussianBlur, astcenc) as ratios against ours in
//! the same run, reporting a missing peer as missing; records each stage's
//! wall time and peak memory; and measures how the end-to-end cost grows
//! with UV size and with frame count. It writes `report.md`,
//! `results.json`, `results.csv` and one PNG per stage and size under
//! `plots/`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

mod peers;
mod write;

use peers::{astcenc, opencv_dis, opencv_gaussian, peer, player};
pub use write::{csv, markdown};

use super::plot::{Point, pareto_front};
use super::{encoders, filters, flow, peak_rss_bytes, propagation};
use super::{speed, views, write_json};
use crate::console::{sample_params, write_sample};

/// What the suite is asked.
#[derive(Debug, Clone)]
pub struct SuiteParams {
    /// Sizes and counts.
    pub plan: Plan,
    /// A Python with OpenCV for the OpenCV peers (`None`: `python3`).
    pub python: Option<PathBuf>,
    /// The `fvv` executable the player stage exports and plays with.
    pub fvv: PathBuf,
}

/// Sizes and counts the suite runs at.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// `quick` or `full`.
    pub name: String,
    /// The two UV sizes every stage runs at.
    pub uv_sizes: [u32; 2],
    /// Capture image size of the samples.
    pub image_size: u32,
    /// Frames of the view-synthesis sample (every second one evaluated).
    pub view_frames: usize,
    /// Frames of the propagation sample.
    pub propagate_frames: usize,
    /// Its drift scale and turn (degrees): the harder built-in sequence.
    pub propagate_drift: f32,
    /// Degrees the figure turns under the fixed light.
    pub propagate_turn: f32,
    /// Timed runs per setting (the median is reported).
    pub runs: usize,
    /// Cutoffs σ of the filter stage.
    pub sigmas: Vec<f32>,
    /// Samples per pixel side of the view stage.
    pub samples: Vec<u32>,
    /// Formats the player stage exports (`fvv export --format`).
    pub player_formats: Vec<String>,
    /// Frames of the player's package.
    pub player_frames: usize,
    /// UV sizes of the cost law over size …
    pub scaling_uv: [u32; 3],
    /// … at this many frames.
    pub scaling_uv_frames: usize,
    /// Frame counts of the cost law over length …
    pub scaling_frames: [usize; 3],
    /// … at this UV size.
    pub scaling_frames_uv: u32,
}

impl Plan {
    /// Small sizes that prove the report still builds (CI).
    #[must_use]
    pub fn quick() -> Self {
        Self {
            name: "quick".into(),
            uv_sizes: [128, 256],
            image_size: 128,
            view_frames: 2,
            propagate_frames: 8,
            propagate_drift: 2.0,
            propagate_turn: 90.0,
            runs: 2,
            sigmas: vec![2.0, 8.0, 32.0],
            samples: vec![1],
            player_formats: vec!["astc".into()],
            player_frames: 6,
            scaling_uv: [64, 128, 256],
            scaling_uv_frames: 4,
            scaling_frames: [4, 8, 16],
            scaling_frames_uv: 64,
        }
    }

    /// The sizes the committed report is made at (minutes).
    #[must_use]
    pub fn full() -> Self {
        Self {
            name: "full".into(),
            uv_sizes: [512, 1024],
            image_size: 512,
            view_frames: 6,
            propagate_frames: 40,
            propagate_drift: 2.0,
            propagate_turn: 90.0,
            runs: 3,
            sigmas: vec![2.0, 4.0, 8.0, 16.0, 32.0],
            samples: vec![1, 3],
            player_formats: ["astc", "astc6x6", "etc2", "bc7"]
                .map(String::from)
                .to_vec(),
            player_frames: 60,
            scaling_uv: [256, 512, 1024],
            scaling_uv_frames: 8,
            scaling_frames: [10, 20, 40],
            scaling_frames_uv: 256,
        }
    }
}

/// One setting of one stage at one size.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Row {
    /// Stage.
    pub stage: String,
    /// UV size.
    pub size: u32,
    /// The setting (preset, rule, method and σ, format, λ …).
    pub setting: String,
    /// The series it is compared within: settings of one stage and size
    /// with the same series share a Pareto front (filters: one per cutoff
    /// σ, which is the artist's choice and changes the error; else empty).
    pub series: String,
    /// What it costs …
    pub cost: f64,
    /// … in this unit.
    pub cost_unit: String,
    /// Its error or score …
    pub error: f64,
    /// … in this unit.
    pub error_unit: String,
    /// Whether a higher `error` is better (a score).
    pub higher_is_better: bool,
    /// Whether it is what the command uses unless told otherwise.
    pub default: bool,
    /// Whether no other setting of the stage at this size is at least as
    /// cheap and at least as good, and better in one.
    pub pareto: bool,
}

/// A stage's run: wall time, memory, and whether it failed.
#[derive(Debug, Clone, Serialize)]
pub struct StageRun {
    /// Stage.
    pub stage: String,
    /// UV size.
    pub size: u32,
    /// Wall time, s.
    pub wall_s: f64,
    /// Peak resident memory of the process that ran it (each stage runs
    /// in a process of its own), MB (10⁶ bytes).
    pub peak_rss_mb: Option<f64>,
    /// Why it failed, if it did.
    pub failed: Option<String>,
}

/// A reference line on a stage's plot.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Reference {
    /// Stage.
    pub stage: String,
    /// UV size.
    pub size: u32,
    /// What it is.
    pub label: String,
    /// Its error or score.
    pub error: f64,
}

/// Another tool measured on the same input in the same run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Peer {
    /// The tool.
    pub name: String,
    /// Stage it compares with.
    pub stage: String,
    /// UV size.
    pub size: u32,
    /// Why it was not measured (not installed, failed), if it was not.
    pub missing: Option<String>,
    /// Setting by setting.
    pub rows: Vec<PeerRow>,
}

/// One setting, ours beside the peer's.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PeerRow {
    /// The setting.
    pub setting: String,
    /// Our time, ms.
    pub ours_ms: f64,
    /// The peer's, ms.
    pub peer_ms: f64,
    /// Ours over the peer's: below 1, ours is faster.
    pub time_ratio: f64,
    /// Our error, where both have one in the same unit.
    pub ours_error: Option<f64>,
    /// The peer's.
    pub peer_error: Option<f64>,
    /// Their unit.
    pub error_unit: String,
}

/// One thread against all of them.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Threads {
    /// What was timed.
    pub what: String,
    /// UV size.
    pub size: u32,
    /// ms per frame on every thread.
    pub ms: f64,
    /// ms per frame on one.
    pub ms_1_thread: f64,
    /// One thread's time over all threads'.
    pub speedup: f64,
}

/// The player on one package.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlayerRun {
    /// `fvv export --format`.
    pub format: String,
    /// UV size.
    pub size: u32,
    /// Package bytes.
    pub package_bytes: u64,
    /// The package's bytes for 10 s at 30 fps, MB.
    pub mb_per_10s: f64,
    /// How the layers reached the GPU.
    pub upload: String,
    /// The adapter.
    pub adapter: String,
    /// Render time per frame: mean, median, 90th and 99th percentile, ms.
    pub render_ms: [f64; 4],
    /// Frames per second the mean render time allows.
    pub fps: f64,
    /// Reading and decoding a frame on the loading thread, mean ms.
    pub load_ms: f64,
    /// Queue writes of a frame, mean ms.
    pub upload_ms: f64,
    /// Peak resident memory of the player's process, MB.
    pub peak_rss_mb: Option<f64>,
}

/// End to end (top layers + propagation, fast preset) at one size.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ScalePoint {
    /// UV size.
    pub uv_size: u32,
    /// Frames.
    pub frames: usize,
    /// Building the top layers, ms per frame.
    pub layers_ms_per_frame: f64,
    /// Propagating, ms per frame.
    pub propagate_ms_per_frame: f64,
    /// Whole sequence, s.
    pub total_s: f64,
    /// Peak resident memory while it ran, MB.
    pub peak_rss_mb: Option<f64>,
}

/// How a cost grows: the exponent b of cost ∝ xᵇ, fitted by least squares
/// in log–log.
#[derive(Debug, Clone, Serialize)]
pub struct CostLaw {
    /// What grows: `texels` (UV size²) or `frames`.
    pub over: &'static str,
    /// Exponent of the layers' ms per frame.
    pub layers_time: f64,
    /// Exponent of propagation's ms per frame.
    pub propagate_time: f64,
    /// Exponent of the whole sequence's time.
    pub total_time: f64,
    /// Exponent of the peak memory.
    pub memory: Option<f64>,
}

/// `results.json`.
#[derive(Debug, Clone, Serialize)]
pub struct SuiteReport {
    /// The plan.
    pub plan: Plan,
    /// Threads of the pool.
    pub threads: usize,
    /// Wall time of the whole run, s.
    pub wall_s: f64,
    /// Every stage's run.
    pub stages: Vec<StageRun>,
    /// Every setting.
    pub rows: Vec<Row>,
    /// Baselines drawn on the plots.
    pub references: Vec<Reference>,
    /// Parallel speed-ups.
    pub threads_speedup: Vec<Threads>,
    /// Peers.
    pub peers: Vec<Peer>,
    /// The player.
    pub player: Vec<PlayerRun>,
    /// End to end against UV size (at `plan.scaling_uv_frames` frames).
    pub scaling_size: Vec<ScalePoint>,
    /// End to end against frames (at `plan.scaling_frames_uv`).
    pub scaling_frames: Vec<ScalePoint>,
    /// The fitted cost laws.
    pub laws: Vec<CostLaw>,
    /// Plots written, relative to the report folder.
    pub plots: Vec<String>,
}

/// Bytes in a megabyte as reported (10⁶).
const MB: f64 = 1e6;

fn mb(b: Option<u64>) -> Option<f64> {
    b.map(|b| b as f64 / MB)
}

/// The stages, each run in a process of its own so that its peak memory
/// is its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    /// Layer building, all threads against one.
    LayersSpeed,
    /// Rendering a free view, all threads against one.
    RenderSpeed,
    /// View synthesis per blend rule, samples and λ.
    Views,
    /// Propagation presets on the harder drifting sample.
    Propagate,
    /// DIS flow presets, beside OpenCV's.
    Flow,
    /// Detail filters per method and cutoff, beside OpenCV's GaussianBlur.
    Filters,
    /// Texture formats, beside astcenc.
    Compression,
    /// Writes the player's sample.
    PlayerSample,
    /// Exports and plays the sample in the plan's `player_formats[i]`.
    Player(usize),
    /// Top layers + propagation over this many frames.
    Scaling(usize),
}

impl Stage {
    /// Its name in the report.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Stage::LayersSpeed => "layers-speed",
            Stage::RenderSpeed => "render-speed",
            Stage::Views => "views",
            Stage::Propagate => "propagate",
            Stage::Flow => "flow",
            Stage::Filters => "filters",
            Stage::Compression => "compression",
            Stage::PlayerSample => "player-sample",
            Stage::Player(_) => "player",
            Stage::Scaling(_) => "scaling",
        }
    }
}

/// One stage at one size, as the suite hands it to a child process
/// (`fvv bench --job <dir>/job.json`, which writes `<dir>/output.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageJob {
    /// The plan.
    pub plan: Plan,
    /// The stage.
    pub stage: Stage,
    /// UV size.
    pub size: u32,
    /// Where it writes its files.
    pub dir: PathBuf,
    /// A Python with OpenCV for the peers.
    pub python: Option<PathBuf>,
    /// The `fvv` executable (the player stage runs `export` and `play`).
    pub fvv: PathBuf,
}

/// What a stage's process sends back.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct StageOutput {
    /// Settings measured.
    pub rows: Vec<Row>,
    /// Baselines.
    pub references: Vec<Reference>,
    /// Thread speed-ups.
    pub threads: Vec<Threads>,
    /// Peers.
    pub peers: Vec<Peer>,
    /// Player runs.
    pub player: Vec<PlayerRun>,
    /// A cost-law point.
    pub scale: Option<ScalePoint>,
    /// The process's peak resident memory, MB.
    pub peak_rss_mb: Option<f64>,
}

/// The folder under the report's that holds each stage's own files (its
/// samples, tables and plots; not part of the report).
pub const STAGES: &str = "stages";

/// The job file's name in a stage's folder.
pub const JOB_FILE: &str = "job.json";

/// The output file's name beside it.
pub const OUTPUT_FILE: &str = "output.json";

/// Runs `job` in a child process (`fvv bench --job`): timed, its output
/// read back, a failure recorded (and printed) instead of ending the suite.
fn stage(p: &SuiteParams, runs: &mut Vec<StageRun>, job: StageJob) -> Option<StageOutput> {
    let (name, size) = (job.stage.name(), job.size);
    eprintln!("bench: {name} at {size}² …");
    let t = Instant::now();
    let r = (|| -> Result<StageOutput> {
        std::fs::create_dir_all(&job.dir)
            .with_context(|| format!("creating {}", job.dir.display()))?;
        let file = job.dir.join(JOB_FILE);
        write_json(&file, &job)?;
        std::fs::remove_file(job.dir.join(OUTPUT_FILE)).ok();
        let status = Command::new(&p.fvv)
            .args(["bench", "--job"])
            .arg(&file)
            .stdout(std::process::Stdio::null())
            .status()
            .with_context(|| format!("running {}", p.fvv.display()))?;
        if !status.success() {
            bail!("its process ended with {status}");
        }
        let out = job.dir.join(OUTPUT_FILE);
        let bytes = std::fs::read(&out).with_context(|| format!("reading {}", out.display()))?;
        Ok(serde_json::from_slice(&bytes)?)
    })();
    let wall_s = t.elapsed().as_secs_f64();
    let failed = r.as_ref().err().map(|e| format!("{e:#}"));
    match &failed {
        Some(e) => eprintln!("bench: {name} at {size}² failed after {wall_s:.1} s: {e}"),
        None => eprintln!("bench: {name} at {size}² took {wall_s:.1} s"),
    }
    runs.push(StageRun {
        stage: name.to_string(),
        size,
        wall_s,
        peak_rss_mb: r.as_ref().ok().and_then(|o| o.peak_rss_mb),
        failed,
    });
    r.ok()
}

/// A row before its front is known.
fn row(
    stage: &str,
    size: u32,
    setting: String,
    cost: (f64, &str),
    error: (f64, &str),
    higher_is_better: bool,
    default: bool,
) -> Row {
    Row {
        stage: stage.into(),
        size,
        setting,
        series: String::new(),
        cost: cost.0,
        cost_unit: cost.1.into(),
        error: error.0,
        error_unit: error.1.into(),
        higher_is_better,
        default,
        pareto: false,
    }
}

fn reference(stage: &str, size: u32, label: &str, error: f64) -> Reference {
    Reference {
        stage: stage.into(),
        size,
        label: label.into(),
        error,
    }
}

/// The (stage, size) groups of `rows`, stages in the order they first
/// appear, sizes ascending within each.
fn groups(rows: &[Row]) -> Vec<(String, u32)> {
    let mut stages: Vec<&str> = Vec::new();
    for r in rows {
        if !stages.contains(&r.stage.as_str()) {
            stages.push(&r.stage);
        }
    }
    let mut out: Vec<(String, u32)> = Vec::new();
    for st in stages {
        let mut sizes: Vec<u32> = rows
            .iter()
            .filter(|r| r.stage == st)
            .map(|r| r.size)
            .collect();
        sizes.sort_unstable();
        sizes.dedup();
        out.extend(sizes.into_iter().map(|z| (st.to_string(), z)));
    }
    out
}

fn group<'a>(rows: &'a [Row], stage: &str, size: u32) -> Vec<&'a Row> {
    rows.iter()
        .filter(|r| r.stage == stage && r.size == size)
        .collect()
}

/// The series of `rows` (see [`Row::series`]), in order of appearance.
fn series<'a>(rows: &[&'a Row]) -> Vec<&'a str> {
    let mut out: Vec<&str> = Vec::new();
    for r in rows {
        if !out.contains(&r.series.as_str()) {
            out.push(&r.series);
        }
    }
    out
}

/// Marks each (stage, size, series)'s Pareto front.
fn mark_fronts(rows: &mut [Row]) {
    let keys: Vec<(String, u32, String)> = groups(rows)
        .into_iter()
        .flat_map(|(stage, size)| {
            let g = group(rows, &stage, size);
            series(&g)
                .into_iter()
                .map(|s| (stage.clone(), size, s.to_string()))
                .collect::<Vec<_>>()
        })
        .collect();
    for (stage, size, series) in keys {
        let idx: Vec<usize> = (0..rows.len())
            .filter(|&i| rows[i].stage == stage && rows[i].size == size && rows[i].series == series)
            .collect();
        let points: Vec<Point> = idx
            .iter()
            .map(|&i| Point {
                label: String::new(),
                x: rows[i].cost,
                y: rows[i].error,
            })
            .collect();
        let higher = rows[idx[0]].higher_is_better;
        for k in pareto_front(&points, higher) {
            rows[idx[k]].pareto = true;
        }
    }
}

/// Least-squares slope of ln y over ln x (NaN with fewer than two usable
/// points).
#[must_use]
pub fn log_slope(x: &[f64], y: &[f64]) -> f64 {
    let pts: Vec<(f64, f64)> = x
        .iter()
        .zip(y)
        .filter(|(a, b)| **a > 0.0 && **b > 0.0 && a.is_finite() && b.is_finite())
        .map(|(a, b)| (a.ln(), b.ln()))
        .collect();
    let n = pts.len() as f64;
    if pts.len() < 2 {
        return f64::NAN;
    }
    let (mx, my) = (
        pts.iter().map(|p| p.0).sum::<f64>() / n,
        pts.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx <= 0.0 { f64::NAN } else { sxy / sxx }
}

fn law(over: &'static str, pts: &[ScalePoint], x: impl Fn(&ScalePoint) -> f64) -> CostLaw {
    let xs: Vec<f64> = pts.iter().map(&x).collect();
    let of =
        |f: &dyn Fn(&ScalePoint) -> f64| log_slope(&xs, &pts.iter().map(f).collect::<Vec<_>>());
    let memory = pts
        .iter()
        .map(|p| p.peak_rss_mb)
        .collect::<Option<Vec<f64>>>()
        .map(|m| log_slope(&xs, &m));
    CostLaw {
        over,
        layers_time: of(&|p| p.layers_ms_per_frame),
        propagate_time: of(&|p| p.propagate_ms_per_frame),
        total_time: of(&|p| p.total_s),
        memory,
    }
}

/// Top layers and propagation (fast preset, unscored) over a drifting
/// sample of `frames` at `uv`, written to `dir` and removed after.
fn scale_point(dir: &Path, plan: &Plan, uv: u32, frames: usize) -> Result<ScalePoint> {
    let scene = dir.join("sample");
    let sample = propagation::BenchSample {
        frames,
        // The cost law is about UV size and frames; the photographs are
        // kept small so the largest point stays seconds, not minutes.
        image_size: plan.image_size.min(256),
        uv_size: uv,
        drift: plan.propagate_drift,
        turn_degrees: plan.propagate_turn,
    };
    write_sample(&scene, &sample.params())?;
    let seq = fvv_core::sequence::Sequence::open(&scene, Default::default())?;
    let key = seq
        .scene()
        .load_labels(0)?
        .context("the sample has no labels_uv")?;
    let keyframes = std::collections::BTreeMap::from([(0, key)]);
    let params = fvv_core::propagate::PropagateParams::preset(fvv_core::flow::Preset::Fast);
    let t = Instant::now();
    let name = scene.display().to_string();
    let (_, r) = propagation::run(&name, &seq, &keyframes, "fast", &params, false, None)?;
    let total_s = t.elapsed().as_secs_f64();
    std::fs::remove_dir_all(&scene).ok();
    Ok(ScalePoint {
        uv_size: uv,
        frames,
        layers_ms_per_frame: r.layers_ms_per_frame,
        propagate_ms_per_frame: r.ms_per_frame,
        total_s,
        peak_rss_mb: mb(peak_rss_bytes()),
    })
}

/// Runs one stage (in the child process `fvv bench --job` starts).
pub fn run_job(job: &StageJob) -> Result<StageOutput> {
    let (plan, size, dir) = (&job.plan, job.size, job.dir.as_path());
    let python = job.python.as_deref();
    let mut o = StageOutput::default();
    let speed_params = speed::SpeedParams {
        uv_size: size,
        image_size: plan.image_size,
        frames: 2,
        width: 800,
        height: 600,
    };
    match job.stage {
        Stage::LayersSpeed => {
            let l = speed::layers(&speed_params)?;
            o.threads.push(Threads {
                what: "layer build".into(),
                size,
                ms: l.ms_per_frame,
                ms_1_thread: l.ms_per_frame_1_thread,
                speedup: l.speedup,
            });
        }
        Stage::RenderSpeed => {
            let r = speed::render(&speed_params)?;
            o.threads.push(Threads {
                what: "render 800×600".into(),
                size,
                ms: r.ms_per_frame,
                ms_1_thread: r.ms_per_frame_1_thread,
                speedup: r.speedup,
            });
        }
        Stage::Views => {
            let params = views::ViewsParams {
                scene: None,
                sample_frames: plan.view_frames,
                image_size: plan.image_size,
                frame_step: 2,
                uv_size: size,
                layers_max: 4,
                samples: plan.samples.clone(),
                width: 800,
                height: 600,
                runs: plan.runs,
            };
            let v = views::run(&params, dir)?;
            let default_rule = fvv_core::blend::BlendRule::default().to_string();
            for r in &v.rows {
                // The sample's photographs are not anti-aliased, so the
                // default (--samples 0) renders them at one sample.
                let is_default = r.blend == default_rule && r.samples == 1;
                if let Some(h) = r.per_layers.last().and_then(|l| l.heldout) {
                    o.rows.push(row(
                        "render",
                        size,
                        format!("{} {}×{}", r.blend, r.samples, r.samples),
                        (r.render_ms, "ms per 800×600 view"),
                        (h, "held-out PSNR dB"),
                        true,
                        is_default,
                    ));
                }
                if !is_default {
                    continue;
                }
                for l in &r.per_layers {
                    let Some(h) = l.heldout else { continue };
                    let bytes = l.layers as f64 * f64::from(size) * f64::from(size) * 4.0;
                    o.rows.push(row(
                        "layers",
                        size,
                        format!("λ={}", l.layers),
                        (bytes / MB, "MB per frame, uncompressed"),
                        (h, "held-out PSNR dB"),
                        true,
                        l.layers == 4,
                    ));
                }
            }
            if let Some(b) = v.best_camera_heldout {
                o.references
                    .push(reference("render", size, "best camera", b));
            }
        }
        Stage::Propagate => {
            let sample = propagation::BenchSample {
                frames: plan.propagate_frames,
                image_size: plan.image_size,
                uv_size: size,
                drift: plan.propagate_drift,
                turn_degrees: plan.propagate_turn,
            };
            let b = propagation::bench(&sample, dir)?;
            for r in &b.presets {
                o.rows.push(row(
                    "propagate",
                    size,
                    r.preset.clone(),
                    (r.ms_per_frame, "propagation ms/frame"),
                    (propagation::last(r, |s| &s.ours).0, "last-frame mIoU"),
                    true,
                    r.preset == propagation::DEFAULT_PRESET,
                ));
            }
            if let Some(r) = b.presets.first() {
                let copy = propagation::last(r, |s| &s.copy).0;
                o.references
                    .push(reference("propagate", size, "copy frame 0", copy));
            }
        }
        Stage::Flow => {
            let f = flow::run(size, plan.runs, dir)?;
            for r in &f.presets {
                o.rows.push(row(
                    "flow",
                    size,
                    r.preset.to_string(),
                    (r.ms_median, "ms per flow"),
                    (r.error.epe_mean, "mean EPE texels"),
                    false,
                    r.preset == "medium",
                ));
            }
            o.references
                .push(reference("flow", size, "no motion", f.zero_flow.epe_mean));
            o.peers.push(peer("opencv DIS", "flow", size, || {
                opencv_dis(python, dir, plan.runs)
            }));
        }
        Stage::Filters => {
            let params = filters::FiltersParams {
                sizes: vec![size],
                sigmas: plan.sigmas.clone(),
                methods: filters::Method::ALL.to_vec(),
                runs: plan.runs,
                budget_s: 10.0,
            };
            let f = filters::run(&params, dir)?;
            let default = fvv_core::detail::DetailParams::default();
            for r in f.sizes.iter().flat_map(|s| &s.rows) {
                let (Some(ms), Some(e)) = (r.ms, r.error) else {
                    continue;
                };
                o.rows.push(Row {
                    series: format!("σ{}", r.sigma),
                    ..row(
                        "filters",
                        size,
                        format!("{} σ{}", r.method, r.sigma),
                        (ms, "ms per split"),
                        (e.band_rms_error, "boundary-band RMS error"),
                        false,
                        // The relighting default: the recursive filter after the seam fill.
                        r.method == "fast+seam" && r.sigma == default.sigma,
                    )
                });
            }
            o.peers
                .push(peer("opencv GaussianBlur", "filters", size, || {
                    opencv_gaussian(python, dir, size, plan)
                }));
        }
        Stage::Compression => {
            use fvv_export::Effort;
            // Every format at the export's default effort; the encoders
            // whose effort changes their output (BC7, ASTC) also faster and
            // more thorough. Formats of one bit rate share a front.
            for effort in [Effort::Fast, Effort::Medium, Effort::Thorough] {
                let default_effort = effort == Effort::default();
                let formats = if default_effort {
                    encoders::Format::ALL.to_vec()
                } else {
                    use encoders::Format::{Astc4x4, Astc6x6, Astc8x8, Bc7};
                    vec![Bc7, Astc4x4, Astc6x6, Astc8x8]
                };
                let params = encoders::EncodersParams {
                    uv_size: size,
                    formats,
                    scene: None,
                    threads: rayon::current_num_threads(),
                    effort,
                };
                let name = format!("{effort:?}").to_lowercase();
                let e = encoders::run(&params, &dir.join(&name))?;
                for r in &e.rows {
                    o.rows.push(Row {
                        series: format!("{:.2} bpt", r.bits_per_texel),
                        ..row(
                            "compression",
                            size,
                            format!(
                                "{} {} {name} ({:.2} bpt)",
                                r.format, r.design, r.bits_per_texel
                            ),
                            (r.encode_ms, "encode ms per layer"),
                            (r.psnr_db, "PSNR dB against uncompressed"),
                            true,
                            // What `fvv export` writes unless told otherwise.
                            default_effort
                                && r.format == "astc8x8"
                                && r.design == "rgb+lossless-map",
                        )
                    });
                }
                if default_effort {
                    let dir = dir.join(&name);
                    o.peers
                        .push(peer("astcenc", "compression", size, || astcenc(&dir, &e)));
                }
            }
        }
        Stage::PlayerSample => {
            write_sample(
                &dir.join("sample"),
                &sample_params(plan.player_frames, plan.image_size, size, false),
            )?;
        }
        Stage::Player(i) => {
            let format = plan
                .player_formats
                .get(i)
                .context("no such player format")?;
            let r = player(&job.fvv, dir, size, format)?;
            o.rows.push(row(
                "player",
                size,
                format!("{format} ({})", r.upload),
                (r.render_ms[0], "render ms per 800×600 frame"),
                (r.mb_per_10s, "package MB per 10 s"),
                false,
                i == 0,
            ));
            o.player.push(r);
        }
        Stage::Scaling(frames) => o.scale = Some(scale_point(dir, plan, size, frames)?),
    }
    // The player's own process, where it ran one, is the stage's peak.
    o.peak_rss_mb = o
        .player
        .iter()
        .filter_map(|r| r.peak_rss_mb)
        .chain(mb(peak_rss_bytes()))
        .reduce(f64::max);
    Ok(o)
}

/// Runs the suite into `out`, each stage a child `fvv bench --job`.
pub fn run(p: &SuiteParams, out: &Path) -> Result<SuiteReport> {
    let plan = &p.plan;
    std::fs::create_dir_all(out.join("plots"))
        .with_context(|| format!("creating {}", out.display()))?;
    let out = out
        .canonicalize()
        .with_context(|| format!("resolving {}", out.display()))?;
    let started = Instant::now();
    let job = |stage: Stage, size: u32, dir: PathBuf| StageJob {
        plan: plan.clone(),
        stage,
        size,
        dir,
        python: p.python.clone(),
        fvv: p.fvv.clone(),
    };
    let mut stages = Vec::new();
    let mut outputs = Vec::new();
    for &size in &plan.uv_sizes {
        for (st, name) in [
            (Stage::LayersSpeed, "speed"),
            (Stage::RenderSpeed, "speed"),
            (Stage::Views, "views"),
            (Stage::Propagate, "propagate"),
            (Stage::Flow, "flow"),
            (Stage::Filters, "filters"),
            (Stage::Compression, "compression"),
        ] {
            let dir = out.join(STAGES).join(format!("{name}-{size}"));
            outputs.extend(stage(p, &mut stages, job(st, size, dir)));
        }
    }
    // The player at the larger size.
    let size = plan.uv_sizes[1];
    let dir = out.join(STAGES).join(format!("player-{size}"));
    if stage(p, &mut stages, job(Stage::PlayerSample, size, dir.clone())).is_some() {
        for i in 0..plan.player_formats.len() {
            outputs.extend(stage(
                p,
                &mut stages,
                job(Stage::Player(i), size, dir.clone()),
            ));
        }
        std::fs::remove_dir_all(dir.join("sample")).ok();
    }
    // How cost grows.
    let mut scaling_size = Vec::new();
    for &uv in &plan.scaling_uv {
        let n = plan.scaling_uv_frames;
        let dir = out.join(STAGES).join(format!("scaling-{uv}-{n}"));
        let o = stage(p, &mut stages, job(Stage::Scaling(n), uv, dir));
        scaling_size.extend(o.and_then(|o| o.scale));
    }
    let mut scaling_frames = Vec::new();
    for &n in &plan.scaling_frames {
        let uv = plan.scaling_frames_uv;
        let dir = out.join(STAGES).join(format!("scaling-{uv}-{n}"));
        let o = stage(p, &mut stages, job(Stage::Scaling(n), uv, dir));
        scaling_frames.extend(o.and_then(|o| o.scale));
    }
    let laws = vec![
        law("texels", &scaling_size, |p| f64::from(p.uv_size).powi(2)),
        law("frames", &scaling_frames, |p| p.frames as f64),
    ];

    let mut rows: Vec<Row> = outputs.iter().flat_map(|o| o.rows.clone()).collect();
    mark_fronts(&mut rows);
    let references: Vec<Reference> = outputs.iter().flat_map(|o| o.references.clone()).collect();
    let plots = write::plots(&out, &rows, &references)?;
    let report = SuiteReport {
        plan: plan.clone(),
        threads: rayon::current_num_threads(),
        wall_s: started.elapsed().as_secs_f64(),
        stages,
        rows,
        references,
        threads_speedup: outputs.iter().flat_map(|o| o.threads.clone()).collect(),
        peers: outputs.iter().flat_map(|o| o.peers.clone()).collect(),
        player: outputs.iter().flat_map(|o| o.player.clone()).collect(),
        scaling_size,
        scaling_frames,
        laws,
        plots,
    };
    write_json(&out.join("results.json"), &report)?;
    for (name, text) in [
        ("results.csv", csv(&report.rows)),
        ("report.md", markdown(&report)),
    ] {
        std::fs::write(out.join(name), text)
            .with_context(|| format!("writing {}", out.join(name).display()))?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_slope_recovers_power_laws() {
        let x = [1.0, 2.0, 4.0, 8.0];
        let y: Vec<f64> = x.iter().map(|v: &f64| 3.0 * v.powf(1.5)).collect();
        assert!((log_slope(&x, &y) - 1.5).abs() < 1e-12);
        let flat = [5.0; 4];
        assert!(log_slope(&x, &flat).abs() < 1e-12);
        assert!(log_slope(&[1.0], &[1.0]).is_nan());
        assert!(log_slope(&[2.0, 2.0], &[1.0, 3.0]).is_nan());
    }

    #[test]
    fn fronts_are_per_stage_and_size() {
        let mut rows = vec![
            row("a", 1, "x".into(), (1.0, "ms"), (0.9, "s"), true, false),
            row("a", 1, "y".into(), (2.0, "ms"), (0.8, "s"), true, true),
            row("a", 2, "z".into(), (5.0, "ms"), (0.1, "s"), true, false),
            row("b", 1, "w".into(), (1.0, "ms"), (3.0, "e"), false, false),
            row("b", 1, "v".into(), (2.0, "ms"), (1.0, "e"), false, false),
        ];
        // Series apart: "u" beats "t" but not "s", which is in another.
        for (name, cost, err, series) in [
            ("s", 1.0, 0.5, "σ2"),
            ("t", 2.0, 0.5, "σ8"),
            ("u", 1.5, 0.6, "σ8"),
        ] {
            rows.push(Row {
                series: series.into(),
                ..row("c", 1, name.into(), (cost, "ms"), (err, "s"), true, false)
            });
        }
        mark_fronts(&mut rows);
        let front: Vec<bool> = rows.iter().map(|r| r.pareto).collect();
        assert_eq!(front, [true, false, true, true, true, true, false, true]);
    }
}
