//! Subcommands of `fvv`, one file each: parse the options, call
//! `fvv-core` (or the benchmark reports in [`crate::report`]), and print a
//! human report or, with `--json`, one JSON object on stdout (progress bars
//! go to stderr, so stdout stays machine-readable). Subcommand names and
//! JSON fields are a contract scripts rely on.
//!
//! Rule: nothing outside this module imports from it; it may use
//! [`crate::report`], [`crate::studio`] and [`crate::console`].

mod bench;
mod demo;
mod eval;
mod export;
mod layers;
mod play;
mod play_window;
mod propagate;
mod relight_eval;
mod render;
mod sample;
mod score;
mod studio;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};

use fvv_core::flow::Preset;
use fvv_core::sequence::{Sequence, SequenceParams};

pub use bench::{BenchArgs, BenchWhat};
pub use demo::DemoArgs;
pub use eval::EvalArgs;
pub use export::ExportArgs;
pub use layers::{LayerCount, LayersArgs};
pub use play::{BackendArg, PlayArgs, PlayMode, UploadArg};
pub use propagate::PropagateArgs;
pub use relight_eval::RelightEvalArgs;
pub use render::RenderArgs;
pub use sample::SampleArgs;
pub use score::ScoreArgs;
pub use studio::StudioArgs;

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
    /// Measure layer building, rendering, propagation or flow.
    Bench(BenchArgs),
    /// The main job on the built-in sample: generate it, build layers, render, report PSNR.
    Demo(DemoArgs),
    /// Open the material segmentation editor on a scene or project (the built-in sample if none).
    Studio(StudioArgs),
    /// Carry keyframe material labels through every frame (probabilistic motion diffusion).
    Propagate(PropagateArgs),
    /// Score a folder of label maps against a scene's ground truth, as `propagate --score` does.
    Score(ScoreArgs),
    /// Relight under the scene's novel light and score against its relit photographs.
    RelightEval(RelightEvalArgs),
    /// Write a capture (or a project's) as a package the player streams.
    Export(ExportArgs),
    /// Play a package with the embedded player: a window, or headless frames and timings.
    Play(PlayArgs),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Sample(a) => sample::run(&a),
        Command::Layers(a) => layers::run(&a),
        Command::Render(a) => render::run(&a),
        Command::Eval(a) => eval::run(&a),
        Command::Bench(a) => bench::run(&a),
        Command::Demo(a) => demo::run(&a),
        Command::Studio(a) => studio::run(&a),
        Command::Propagate(a) => propagate::run(&a),
        Command::Score(a) => score::run(&a),
        Command::RelightEval(a) => relight_eval::run(&a),
        Command::Export(a) => export::run(&a),
        Command::Play(a) => play::run(&a),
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
    /// How cameras are weighed: paper (Eq. 1), ulr (unstructured lumigraph,
    /// per pixel) or natural (natural neighbours of the camera directions).
    #[arg(long, default_value_t = fvv_core::blend::BlendRule::default(), value_parser = parse_blend)]
    pub blend: fvv_core::blend::BlendRule,
}

/// Parses a blend rule's name.
fn parse_blend(s: &str) -> Result<fvv_core::blend::BlendRule, String> {
    fvv_core::blend::BlendRule::parse(s).ok_or_else(|| {
        let names: Vec<&str> = fvv_core::blend::BlendRule::ALL
            .iter()
            .map(|r| r.name())
            .collect();
        format!("unknown blend rule `{s}`: one of {}", names.join(", "))
    })
}

impl BlendArgs {
    /// The renderer's parameters with this k, γ and rule.
    #[must_use]
    pub fn render_params(&self) -> fvv_core::render::RenderParams {
        fvv_core::render::RenderParams {
            k: self.k,
            gamma: self.gamma,
            blend: self.blend,
            ..Default::default()
        }
    }
}

/// Speed/accuracy presets of propagation.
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
    pub fn preset(self) -> Preset {
        match self {
            Self::Fast => Preset::Fast,
            Self::Medium => Preset::Medium,
            Self::Accurate => Preset::Accurate,
        }
    }
}

/// Opens a scene as a sequence with the default layer builder, no cache.
pub fn open_sequence(path: &Path) -> Result<Sequence> {
    open_sequence_with(path, SequenceParams::default())
}

/// Sequence parameters of the commands: the defaults, with silhouette
/// refinement when asked for.
#[must_use]
pub fn sequence_params(refine_silhouettes: bool) -> SequenceParams {
    SequenceParams {
        refine: refine_silhouettes.then(fvv_core::refine::RefineParams::default),
        ..SequenceParams::default()
    }
}

/// Opens a scene as a sequence with `params`.
pub fn open_sequence_with(path: &Path, params: SequenceParams) -> Result<Sequence> {
    Sequence::open(path, params).with_context(|| format!("opening scene {}", path.display()))
}

/// Where `fvv` writes its outputs by default.
#[must_use]
pub fn default_out(name: &str) -> PathBuf {
    Path::new("out").join(name)
}
