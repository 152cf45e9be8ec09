//! `fvv export`: a capture (or a project's capture) into a package the
//! player streams.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};

use fvv_core::relight::LabelSource;
use fvv_export::{LayeredParams, RelitParams, export_both, export_layered, export_relit};
use fvv_package::TextureFormat;
use fvv_package::ktx2::Supercompression;
use fvv_package::manifest::BlendParams;

use super::{BlendArgs, open_sequence_with, sequence_params};
use crate::console::bar;

/// What the package holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ExportMode {
    /// The λ texture layers with their camera maps (Eq. 1).
    Layered,
    /// Material map, detail map and materials (Eq. 2).
    Relit,
    /// Both in one package (the geometry once).
    Both,
}

/// Colour format of the texture layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ExportFormat {
    /// ASTC 8x8 (2 bits per texel; phones).
    #[value(alias = "astc8x8")]
    Astc,
    /// ASTC 6x6 (3.56 bits per texel).
    Astc6x6,
    /// ASTC 4x4 (8 bits per texel).
    Astc4x4,
    /// ETC2 RGB (4 bits per texel; every GLES3 phone).
    Etc2,
    /// BC7 (8 bits per texel; desktops).
    Bc7,
}

impl ExportFormat {
    fn texture_format(self) -> TextureFormat {
        match self {
            Self::Astc => TextureFormat::Astc8x8Srgb,
            Self::Astc6x6 => TextureFormat::Astc6x6Srgb,
            Self::Astc4x4 => TextureFormat::Astc4x4Srgb,
            Self::Etc2 => TextureFormat::Etc2Rgb8Srgb,
            Self::Bc7 => TextureFormat::Bc7Srgb,
        }
    }
}

/// `fvv export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Scene folder (or its scene.json), or a project folder (its scene).
    pub input: PathBuf,
    /// The package file to write (written to `<out>.partial`, renamed when
    /// complete).
    #[arg(long)]
    pub out: PathBuf,
    /// What the package holds.
    #[arg(long, value_enum, default_value_t = ExportMode::Layered)]
    pub mode: ExportMode,
    /// Colour format of the texture layers.
    #[arg(long, value_enum, default_value_t = ExportFormat::Astc)]
    pub format: ExportFormat,
    /// Side of the texture layers in texels (at most 2048).
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Layers per frame (λ).
    #[arg(long, default_value_t = 4)]
    pub layers: usize,
    /// First frame and one past the last, `a..b` (all frames if absent).
    #[arg(long)]
    pub frames: Option<String>,
    /// Frames per second the player plays at.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f32,
    /// k, γ and the rule the player blends with (stored in the manifest).
    #[command(flatten)]
    pub blend: BlendArgs,
    /// Move each frame's proxy so its outlines follow the photographs'
    /// first (silhouette consistency; frames whose outlines already agree
    /// are left as they are).
    #[arg(long)]
    pub refine_silhouettes: bool,
    /// Relit: label maps per frame (`frame_NNNN.png`, as `fvv propagate`
    /// writes); if absent, a project's labels (with its tuned materials,
    /// cutoff and lights), or the scene's own `labels_uv`.
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// Store the layers' block data as it is, without zlib
    /// supercompression (and without making unread texels constant).
    #[arg(long)]
    pub no_supercompression: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// The scene folder of a scene or project path, and the project's data.
fn scene_of(input: &Path) -> Result<(PathBuf, Option<fvv_core::project::ProjectData>)> {
    if input.join("project.json").exists() {
        let data = fvv_core::project::load(input, fvv_core::project::Slot::Main)
            .with_context(|| format!("opening project {}", input.display()))?;
        let scene = fvv_core::project::resolve_scene_path(input, &data.scene);
        return Ok((scene, Some(data)));
    }
    Ok((input.to_path_buf(), None))
}

pub(super) fn frame_range(s: &str) -> Result<std::ops::Range<usize>> {
    let Some((a, b)) = s.split_once("..") else {
        bail!("--frames takes a..b (first frame, one past the last), got {s}");
    };
    let (a, b): (usize, usize) = (a.trim().parse()?, b.trim().parse()?);
    if a >= b {
        bail!("--frames {s} is empty");
    }
    Ok(a..b)
}

pub(super) fn run(a: &ExportArgs) -> Result<()> {
    let (scene, project) = scene_of(&a.input)?;
    let seq = open_sequence_with(&scene, sequence_params(a.refine_silhouettes))?;
    let frames = a.frames.as_deref().map(frame_range).transpose()?;
    // A project's relit package carries its labels, tuned materials, cutoff
    // and lights; `--labels` replaces the labels.
    let mut relit = match &project {
        Some(p) => RelitParams::from_project(p, a.uv_size),
        None => RelitParams {
            uv_size: a.uv_size,
            ..RelitParams::default()
        },
    };
    if project.is_none() {
        relit.estimate.detail.sigma = fvv_core::relight::default_sigma(a.uv_size);
        relit.labels = LabelSource::Scene;
    }
    if let Some(dir) = &a.labels {
        relit.labels = LabelSource::Folder(dir.clone());
    }
    relit.frames = frames.clone();
    relit.frame_rate = a.fps;
    let layered = LayeredParams {
        uv_size: a.uv_size,
        layers: a.layers,
        format: a.format.texture_format(),
        frames,
        frame_rate: a.fps,
        blend: BlendParams {
            k: a.blend.k as u32,
            gamma: a.blend.gamma,
            rule: fvv_export::layered::stored_blend_rule(a.blend.blend),
        },
        supercompression: if a.no_supercompression {
            Supercompression::None
        } else {
            Supercompression::Zlib
        },
        ..LayeredParams::default()
    };
    let (pb, progress) = bar("export");
    let report = match a.mode {
        ExportMode::Layered => export_layered(&seq, &a.out, &layered, &progress)?,
        ExportMode::Relit => export_relit(&seq, &a.out, &relit, &progress)?,
        ExportMode::Both => export_both(&seq, &a.out, &layered, &relit, &progress)?,
    };
    pb.finish_and_clear();
    let Some(r) = report else {
        bail!("export cancelled; nothing was written");
    };
    print_report(a, &r)
}

fn print_report(a: &ExportArgs, r: &fvv_export::ExportReport) -> Result<()> {
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "{}: {} frames × {} layers ({}), {:.1} MB, {:.1} MB per 10 s, {:.1} s",
            r.path.display(),
            r.frames,
            r.layers,
            r.format,
            r.bytes as f64 / 1e6,
            r.bytes_per_10s / 1e6,
            r.seconds
        );
        for (kind, bytes) in &r.bytes_by_kind {
            println!("  {kind:<12} {:>10.1} KB", *bytes as f64 / 1e3);
        }
        println!(
            "  layers' block data {:.1} MB before supercompression; {:.1} % of layer texels unread",
            r.block_layer_bytes as f64 / 1e6,
            r.unread_texel_share * 100.0
        );
        for sk in &r.skipped {
            println!(
                "  skipped {}: {:.1} MB ({})",
                sk.kind,
                sk.bytes as f64 / 1e6,
                sk.reason
            );
        }
        if !r.unused_cameras.is_empty() {
            println!("  cameras no texel names: {}", r.unused_cameras.join(", "));
        }
        println!(
            "  uncompressed layers {:.1} MB; positions within {:?} m; {} vertices ({} in the capture, split at UV seams)",
            r.uncompressed_layer_bytes as f64 / 1e6,
            r.position_error,
            r.vertices.0,
            r.vertices.1
        );
    }
    Ok(())
}
