//! Subcommands of `fvv`. Each parses its options, calls `fvv-core`, and
//! prints a human report or, with `--json`, one JSON object on stdout
//! (progress bars go to stderr, so stdout stays machine-readable).
//! Subcommand names and JSON fields are a contract scripts rely on.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use glam::Vec3;
use indicatif::{ProgressBar, ProgressStyle};

use fvv_core::camera::Camera;
use fvv_core::eval::{EvalParams, EvalReport, GroupPair, evaluate, frame_list};
use fvv_core::layer_files::{self, LayersManifest};
use fvv_core::layers::{LayerParams, UvAtlas, build_layers};
use fvv_core::metrics::{MaskParams, psnr};
use fvv_core::render::{BlendMode, RenderParams, ViewGeometry, render_view};
use fvv_core::scene::Scene;
use fvv_core::texture::LinearImage;

/// Free-viewpoint video studio: layered view-dependent textures from
/// multi-view capture, rendering and evaluation.
#[derive(Debug, Parser)]
#[command(name = "fvv", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Write the built-in synthetic capture (exact ground truth) as a scene.
    Sample(SampleArgs),
    /// Build the texture layers of every frame of a scene.
    Layers(LayersArgs),
    /// Render one view of one frame from the layers.
    Render(RenderArgs),
    /// Score renders of every capture and held-out camera against the photographs.
    Eval(EvalArgs),
    /// Measure layer building or rendering speed.
    Bench(BenchArgs),
    /// The main job on the built-in sample: generate it, build layers, render, report PSNR.
    Demo(DemoArgs),
    /// Open the material segmentation editor on a scene or project (the built-in sample if none).
    Studio(StudioArgs),
    /// Carry keyframe material labels through every frame (probabilistic motion diffusion).
    Propagate(PropagateArgs),
}

/// `fvv sample`.
#[derive(Debug, Args)]
pub struct SampleArgs {
    /// Output folder.
    pub dir: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 60)]
    pub frames: usize,
    /// Camera image width and height in pixels.
    #[arg(long, default_value_t = 512)]
    pub image_size: u32,
    /// Size of the ground-truth label maps.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Write an imperfectly tracked proxy whose vertices slide over the true surface.
    #[arg(long)]
    pub proxy: bool,
}

/// λ: a number, or `auto` to choose by held-out PSNR.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LayerCount {
    /// Exactly this many.
    Fixed(usize),
    /// Chosen by the held-out rule of `fvv eval`.
    Auto,
}

fn parse_layer_count(s: &str) -> Result<LayerCount, String> {
    if s == "auto" {
        return Ok(LayerCount::Auto);
    }
    match s.parse::<usize>() {
        Ok(n) if (1..=fvv_core::layers::MAX_LAYERS).contains(&n) => Ok(LayerCount::Fixed(n)),
        _ => Err(format!(
            "expected `auto` or 1..={}",
            fvv_core::layers::MAX_LAYERS
        )),
    }
}

/// Options shared by commands that blend views.
#[derive(Debug, Clone, Args)]
pub struct BlendArgs {
    /// Cameras blended per pixel (k of Eq. 1).
    #[arg(long, default_value_t = 3)]
    pub k: usize,
    /// Angular fall-off γ of Eq. 1, radians.
    #[arg(long, default_value_t = 0.7)]
    pub gamma: f32,
}

/// `fvv layers`.
#[derive(Debug, Args)]
pub struct LayersArgs {
    /// Scene folder or its scene.json.
    pub scene: PathBuf,
    /// Output folder (layers.json and frame_NNNN/layer_K.png).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of layers λ, or `auto`.
    #[arg(long, default_value = "4", value_parser = parse_layer_count)]
    pub layers: LayerCount,
    /// UV texture size.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Frames evaluated by `--layers auto` (spread over the sequence).
    #[arg(long, default_value_t = 6)]
    pub auto_frames: usize,
    /// Blending used by `--layers auto`.
    #[command(flatten)]
    pub blend: BlendArgs,
    /// Print a JSON summary instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `fvv render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Scene folder or its scene.json.
    pub scene: PathBuf,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Frame index.
    #[arg(long, default_value_t = 0)]
    pub frame: usize,
    /// Render from this scene camera (its photograph, if any, is used to report PSNR).
    #[arg(long, conflicts_with = "eye")]
    pub camera: Option<String>,
    /// Free viewpoint: eye position x,y,z (metres).
    #[arg(long, value_parser = parse_vec3, requires = "target")]
    pub eye: Option<Vec3>,
    /// Free viewpoint: point looked at, x,y,z.
    #[arg(long, value_parser = parse_vec3)]
    pub target: Option<Vec3>,
    /// Free viewpoint image width.
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    /// Free viewpoint image height.
    #[arg(long, default_value_t = 600)]
    pub height: u32,
    /// Free viewpoint vertical field of view, degrees.
    #[arg(long, default_value_t = 40.0)]
    pub fov: f32,
    /// Prebuilt layers (from `fvv layers`); built for this frame if absent.
    #[arg(long)]
    pub layers_dir: Option<PathBuf>,
    /// Layers used (λ); all available if absent.
    #[arg(long)]
    pub layers: Option<usize>,
    /// UV size when building layers here.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Best camera only (top layer), the baseline.
    #[arg(long)]
    pub best_camera: bool,
    /// Blending.
    #[command(flatten)]
    pub blend: BlendArgs,
}

fn parse_vec3(s: &str) -> Result<Vec3, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f32>()
                .map_err(|_| format!("`{t}` is not a number"))
        })
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vec3::new(x, y, z)),
        _ => Err("expected three finite numbers x,y,z".into()),
    }
}

/// `fvv eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Scene folder or its scene.json.
    pub scene: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Evaluate every N-th frame.
    #[arg(long, default_value_t = 1)]
    pub frame_step: usize,
    /// Evaluate at most this many frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// UV texture size of the layers.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Largest λ in the table.
    #[arg(long, default_value_t = 4)]
    pub layers_max: usize,
    /// Blending.
    #[command(flatten)]
    pub blend: BlendArgs,
}

/// What `fvv bench` measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchWhat {
    /// Layer building per frame.
    Layers,
    /// Rendering one free view per frame.
    Render,
    /// Label propagation on the sample with drift, per preset, scored.
    Propagate,
    /// DIS flow per preset on a sample texture under a known warp: time and endpoint error.
    Flow,
}

/// `fvv bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// What to time.
    pub what: BenchWhat,
    /// UV texture size.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Capture image size of the generated sample.
    #[arg(long, default_value_t = 512)]
    pub image_size: u32,
    /// Frames timed.
    #[arg(long, default_value_t = 5)]
    pub frames: usize,
    /// Render width.
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    /// Render height.
    #[arg(long, default_value_t = 600)]
    pub height: u32,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Where `bench propagate` and `bench flow` write their files
    /// (default out/bench-propagate, out/bench-flow).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Timed runs per preset of `bench flow` (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
}

/// `fvv demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where the sample, layers and renders go.
    #[arg(long, default_value = "out/demo")]
    pub dir: PathBuf,
    /// Number of frames of the sample.
    #[arg(long, default_value_t = 60)]
    pub frames: usize,
    /// Evaluate every N-th frame.
    #[arg(long, default_value_t = 4)]
    pub frame_step: usize,
    /// Use the imperfectly tracked proxy.
    #[arg(long)]
    pub proxy: bool,
}

/// `fvv studio`.
#[derive(Debug, Args)]
pub struct StudioArgs {
    /// A scene folder or a project folder; the built-in sample if absent.
    pub path: Option<PathBuf>,
    /// Where the built-in sample is written when no path is given.
    #[arg(long, default_value = "out/studio/sample")]
    pub sample_dir: PathBuf,
}

/// Speed/accuracy presets of `fvv propagate`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PresetArg {
    /// Fastest.
    Fast,
    /// Balanced.
    Medium,
    /// Most accurate.
    Accurate,
}

impl PresetArg {
    /// The flow preset it maps to.
    #[must_use]
    pub fn preset(self) -> fvv_core::flow::Preset {
        match self {
            Self::Fast => fvv_core::flow::Preset::Fast,
            Self::Medium => fvv_core::flow::Preset::Medium,
            Self::Accurate => fvv_core::flow::Preset::Accurate,
        }
    }
}

fn parse_keyframe(s: &str) -> Result<(usize, PathBuf), String> {
    let (f, p) = s.split_once('=').ok_or("expected FRAME=labels.png")?;
    let f = f
        .trim()
        .parse::<usize>()
        .map_err(|_| format!("`{f}` is not a frame number"))?;
    Ok((f, PathBuf::from(p)))
}

/// `fvv propagate`.
#[derive(Debug, Args)]
pub struct PropagateArgs {
    /// Scene folder or its scene.json.
    pub scene: PathBuf,
    /// A labelled frame, `FRAME=labels.png` (palette indices, 0 = none); repeat for more.
    #[arg(long = "keyframe", value_parser = parse_keyframe, required = true)]
    pub keyframes: Vec<(usize, PathBuf)>,
    /// Output folder: frame_NNNN.png per frame.
    #[arg(long)]
    pub out: PathBuf,
    /// Speed/accuracy trade-off.
    #[arg(long, value_enum, default_value = "medium")]
    pub preset: PresetArg,
    /// Score every frame against the scene's labels_uv and print one JSON object.
    #[arg(long)]
    pub score: bool,
    /// Weight (0..=1) of the keyframe anchor instead of the preset's: higher
    /// holds labels to the keyframe (right for a well tracked mesh), lower
    /// follows texture that slides over it.
    #[arg(long, value_parser = parse_unit)]
    pub anchor: Option<f32>,
    /// Estimate the keyframe anchor every this many frames instead of the
    /// preset's (0 = never).
    #[arg(long)]
    pub anchor_every: Option<usize>,
}

fn parse_unit(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!("{s} is not a number between 0 and 1")),
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Sample(a) => sample(&a),
        Command::Layers(a) => layers(&a),
        Command::Render(a) => render(&a),
        Command::Eval(a) => eval(&a),
        Command::Bench(a) => crate::bench::run(&a),
        Command::Demo(a) => demo(&a),
        Command::Studio(a) => studio(&a),
        Command::Propagate(a) => crate::propagate::run(&a).map(|_| ()),
    }
}

/// A progress bar on stderr with a message.
pub fn progress_bar(total: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(total as u64);
    if let Ok(style) =
        ProgressStyle::with_template("{msg:>10} [{bar:40}] {pos}/{len} {elapsed_precise} eta {eta}")
    {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_message(what.to_string());
    pb
}

fn sample(a: &SampleArgs) -> Result<()> {
    write_sample(&a.dir, a.frames, a.image_size, a.uv_size, a.proxy)?;
    println!("wrote {} ({} frames)", a.dir.display(), a.frames);
    Ok(())
}

/// Writes the built-in sample with a progress bar.
pub fn write_sample(
    dir: &Path,
    frames: usize,
    image_size: u32,
    uv_size: u32,
    proxy: bool,
) -> Result<()> {
    let params = fvv_samples::SampleParams {
        frames,
        image_size,
        uv_size,
        proxy,
        ..Default::default()
    };
    let pb = progress_bar(frames, "sample");
    fvv_samples::write_sample(dir, &params, &|done, _| pb.set_position(done as u64))
        .with_context(|| format!("writing the sample to {}", dir.display()))?;
    pb.finish_and_clear();
    Ok(())
}

fn open_scene(path: &Path) -> Result<Scene> {
    Scene::open(path).with_context(|| format!("opening scene {}", path.display()))
}

fn eval_params(uv_size: u32, layers_max: usize, blend: &BlendArgs) -> EvalParams {
    EvalParams {
        uv_size,
        layers_max,
        render: RenderParams {
            k: blend.k,
            gamma: blend.gamma,
            ..Default::default()
        },
        ..Default::default()
    }
}

fn run_eval(scene: &Scene, params: &EvalParams) -> Result<EvalReport> {
    let n = frame_list(scene.frames(), params.frame_step, params.max_frames).len();
    let pb = progress_bar(n, "eval");
    let cancel = AtomicBool::new(false);
    let report = evaluate(
        scene,
        params,
        &|done, _| pb.set_position(done as u64),
        &cancel,
    )?;
    pb.finish_and_clear();
    Ok(report)
}

fn layers(a: &LayersArgs) -> Result<()> {
    let scene = open_scene(&a.scene)?;
    let (count, auto) = match a.layers {
        LayerCount::Fixed(n) => (n, None),
        LayerCount::Auto => {
            let step = (scene.frames() / a.auto_frames.max(1)).max(1);
            let params = EvalParams {
                frame_step: step,
                max_frames: Some(a.auto_frames.max(1)),
                ..eval_params(a.uv_size, 4, &a.blend)
            };
            let report = run_eval(&scene, &params)?;
            (report.layers, Some(report))
        }
    };
    let cams: Vec<Camera> = scene
        .capture
        .iter()
        .map(|&i| scene.cameras[i].clone())
        .collect();
    let atlas = UvAtlas::new(&scene.topology, a.uv_size, EvalParams::default().gutter)?;
    let lp = LayerParams {
        layers: count.min(cams.len()),
        ..Default::default()
    };
    let manifest = LayersManifest {
        format: layer_files::FORMAT.into(),
        version: layer_files::VERSION,
        scene: a.scene.display().to_string(),
        layers: lp.layers,
        uv_size: a.uv_size,
        cameras: cams.iter().map(|c| c.name.clone()).collect(),
        frames: (0..scene.frames()).collect(),
    };
    let pb = progress_bar(scene.frames(), "layers");
    let mut build_ms = 0.0;
    for f in 0..scene.frames() {
        let positions = scene.load_positions(f)?;
        let images = load_capture(&scene, f)?;
        let t = Instant::now();
        let stack = build_layers(&atlas, &scene.topology, &positions, &cams, &images, &lp)
            .with_context(|| format!("frame {f}"))?;
        build_ms += t.elapsed().as_secs_f64() * 1e3;
        layer_files::write_stack(&a.out, f, &stack)?;
        pb.inc(1);
    }
    // The manifest goes last: a folder without one is an interrupted build.
    layer_files::write_manifest(&a.out, &manifest)?;
    pb.finish_and_clear();
    let ms = build_ms / scene.frames() as f64;
    if a.json {
        let v = serde_json::json!({
            "out": a.out.display().to_string(),
            "layers": lp.layers,
            "auto": auto.as_ref().map(|r| serde_json::json!({
                "rule": r.layers_rule,
                "per_layers": r.per_layers,
                "frames": r.frames,
            })),
            "uv_size": a.uv_size,
            "frames": scene.frames(),
            "build_ms_per_frame": ms,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        if let Some(r) = &auto {
            println!("λ table on frames {:?} ({}):", r.frames, r.layers_rule);
            print_layer_table(r);
            println!("chose λ = {}", r.layers);
        }
        println!(
            "wrote {} frames × {} layers at {}² to {} ({ms:.1} ms/frame to build)",
            scene.frames(),
            lp.layers,
            a.uv_size,
            a.out.display()
        );
    }
    Ok(())
}

/// Decodes the capture images of one frame, in camera-map order.
pub fn load_capture(scene: &Scene, frame: usize) -> Result<Vec<LinearImage>> {
    use rayon::prelude::*;
    Ok(scene
        .capture
        .par_iter()
        .map(|&c| scene.load_image(c, frame))
        .collect::<Result<Vec<_>, _>>()?)
}

fn render(a: &RenderArgs) -> Result<()> {
    let scene = open_scene(&a.scene)?;
    let positions = scene.load_positions(a.frame)?;
    let cams: Vec<Camera> = scene
        .capture
        .iter()
        .map(|&i| scene.cameras[i].clone())
        .collect();
    let (view_cam, cam_index) = match (&a.camera, a.eye, a.target) {
        (Some(name), _, _) => {
            let Some(i) = scene.camera_index(name) else {
                let names: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
                bail!(
                    "no camera `{name}` in the scene; it has {}",
                    names.join(", ")
                );
            };
            (scene.cameras[i].clone(), Some(i))
        }
        (None, Some(eye), Some(target)) => (
            Camera::look_at("free", a.width, a.height, a.fov.to_radians(), eye, target)
                .context("free viewpoint")?,
            None,
        ),
        _ => bail!("give --camera NAME, or --eye x,y,z with --target x,y,z"),
    };
    let stack = match &a.layers_dir {
        Some(dir) => {
            let m = layer_files::read_manifest(dir)?;
            if m.cameras != cams.iter().map(|c| c.name.clone()).collect::<Vec<_>>() {
                bail!(
                    "{}: layers were built for cameras {:?}, the scene has {:?}",
                    dir.display(),
                    m.cameras,
                    scene.file.capture_cameras
                );
            }
            layer_files::read_stack(dir, a.frame, &m)?
        }
        None => {
            let atlas = UvAtlas::new(&scene.topology, a.uv_size, EvalParams::default().gutter)?;
            let images = load_capture(&scene, a.frame)?;
            build_layers(
                &atlas,
                &scene.topology,
                &positions,
                &cams,
                &images,
                &LayerParams::default(),
            )?
        }
    };
    let params = RenderParams {
        k: a.blend.k,
        gamma: a.blend.gamma,
        layers: a.layers.unwrap_or(usize::MAX),
        mode: if a.best_camera {
            BlendMode::BestCamera
        } else {
            BlendMode::Blend
        },
    };
    let t = Instant::now();
    let geom = ViewGeometry::new(&view_cam, &scene.topology, &positions)?;
    let img = render_view(&geom, &stack, &cams, &params)?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    img.to_rgba8()
        .save(&a.out)
        .with_context(|| format!("writing {}", a.out.display()))?;
    print!(
        "wrote {} ({}x{}, {ms:.1} ms)",
        a.out.display(),
        img.width,
        img.height
    );
    if let Some(i) = cam_index {
        let photo = scene.load_image(i, a.frame)?;
        if let Some(p) = psnr(&photo, &img, &MaskParams::default())? {
            print!(
                ", PSNR {p:.2} dB against {}",
                scene.image_path(i, a.frame)?.display()
            );
        }
    }
    println!();
    Ok(())
}

fn fmt_group(g: &Option<fvv_core::eval::GroupStats>) -> String {
    match g {
        Some(g) => format!("{:6.2} {:6.2} {:6.2}", g.psnr_avg, g.psnr_max, g.psnr_min),
        None => format!("{:>20}", "-"),
    }
}

fn print_layer_table(r: &EvalReport) {
    println!(
        "  {:<12} {:>20}   {:>20}",
        "", "capture avg/max/min", "held-out avg/max/min"
    );
    let row = |name: String, p: &GroupPair| {
        println!(
            "  {name:<12} {}   {}",
            fmt_group(&p.capture),
            fmt_group(&p.heldout)
        )
    };
    for l in &r.per_layers {
        row(format!("λ = {}", l.layers), &l.scores);
    }
    row("best camera".into(), &r.best_camera);
}

/// Prints an evaluation report for people.
pub fn print_report(name: &str, r: &EvalReport) {
    println!(
        "{name}: {} frames evaluated, UV {}², k = {}, γ = {}",
        r.frames.len(),
        r.uv_size,
        r.k,
        r.gamma
    );
    println!("PSNR (dB) over the figure, per-frame avg/max/min:");
    print_layer_table(r);
    println!("λ = {} chosen ({})", r.layers, r.layers_rule);
    println!(
        "capture {} dB, held-out {} dB at λ = {}",
        r.chosen
            .capture
            .as_ref()
            .map_or("-".into(), |g| format!("{:.2}", g.psnr_avg)),
        r.chosen
            .heldout
            .as_ref()
            .map_or("-".into(), |g| format!("{:.2}", g.psnr_avg)),
        r.layers
    );
    println!("mask: {}", r.mask);
    println!(
        "time: layers {:.1} ms/frame, shading {:.1} ms/view, total {:.1} s",
        r.timing.layers_ms_per_frame, r.timing.render_ms_per_view, r.timing.total_s
    );
}

fn eval(a: &EvalArgs) -> Result<()> {
    let scene = open_scene(&a.scene)?;
    let params = EvalParams {
        frame_step: a.frame_step,
        max_frames: a.max_frames,
        ..eval_params(a.uv_size, a.layers_max, &a.blend)
    };
    let report = run_eval(&scene, &params)?;
    if a.json {
        let mut v = serde_json::to_value(&report)?;
        if let Some(o) = v.as_object_mut() {
            o.insert(
                "scene".into(),
                serde_json::Value::String(a.scene.display().to_string()),
            );
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_report(&a.scene.display().to_string(), &report);
    }
    Ok(())
}

fn studio(a: &StudioArgs) -> Result<()> {
    let path = match &a.path {
        Some(p) => p.clone(),
        None => {
            if !a.sample_dir.join("scene.json").exists() {
                println!("writing the built-in sample to {}", a.sample_dir.display());
                write_sample(&a.sample_dir, 60, 512, 1024, false)?;
            }
            a.sample_dir.clone()
        }
    };
    crate::studio::run(Some(path))
}

fn demo(a: &DemoArgs) -> Result<()> {
    let scene_dir = a.dir.join(if a.proxy { "sample-proxy" } else { "sample" });
    println!(
        "1/4 generating the built-in sample in {}",
        scene_dir.display()
    );
    let t = Instant::now();
    write_sample(&scene_dir, a.frames, 512, 1024, a.proxy)?;
    println!(
        "    {} frames in {:.1} s",
        a.frames,
        t.elapsed().as_secs_f64()
    );
    let scene = open_scene(&scene_dir)?;
    println!(
        "2/4 building layers of every {}-th frame and rendering every camera",
        a.frame_step
    );
    let params = EvalParams {
        frame_step: a.frame_step,
        ..EvalParams::default()
    };
    let report = run_eval(&scene, &params)?;
    println!("3/4 rendering a free viewpoint of frame 0");
    let out = a.dir.join("render_free.png");
    render(&RenderArgs {
        scene: scene_dir.clone(),
        out,
        frame: 0,
        camera: None,
        eye: Some(Vec3::new(2.2, 1.6, 2.4)),
        target: Some(Vec3::new(0.0, 0.95, 0.0)),
        width: 800,
        height: 600,
        fov: 40.0,
        layers_dir: None,
        layers: Some(report.layers),
        uv_size: 1024,
        best_camera: false,
        blend: BlendArgs { k: 3, gamma: 0.7 },
    })?;
    println!("4/4 report");
    print_report(&scene_dir.display().to_string(), &report);
    Ok(())
}
