//! `fvv propagate`: keyframe labels carried through a scene, written as
//! label maps, optionally scored against the scene's ground truth beside
//! two baselines (copying the first keyframe; a hard nearest-neighbour
//! warp along the frame-to-frame flow).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use fvv_core::labels::{read_label_png, write_label_png};
use fvv_core::propagate::{MatchFeatures, PropagateParams};

use super::{PresetArg, open_sequence};

fn parse_keyframe(s: &str) -> Result<(usize, PathBuf), String> {
    let (f, p) = s.split_once('=').ok_or("expected FRAME=labels.png")?;
    let f = f
        .trim()
        .parse::<usize>()
        .map_err(|_| format!("`{f}` is not a frame number"))?;
    Ok((f, PathBuf::from(p)))
}

fn parse_unit(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!("{s} is not a number between 0 and 1")),
    }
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
    /// Also write the top layers the propagation ran on to this folder:
    /// frame_NNNN.png, RGBA8 with the camera map in alpha (0 = no data).
    #[arg(long)]
    pub top_out: Option<PathBuf>,
    /// How the motion straight to the keyframe is estimated instead of the
    /// preset's.
    #[arg(long, value_enum)]
    pub key_motion: Option<KeyMotionArg>,
    /// What the motion to the keyframe matches instead of the preset's.
    #[arg(long = "match", value_enum)]
    pub matching: Option<MatchArg>,
}

/// `--key-motion`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum KeyMotionArg {
    /// Vertex displacements of the UV mesh, linear inside each triangle.
    Mesh,
    /// A dense DIS flow.
    Dis,
}

/// `--match`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MatchArg {
    /// Luma of the sRGB code values.
    Luma,
    /// Local log-luminance contrast and chromaticity, which smooth shading
    /// changes do not alter.
    ShadingFree,
}

pub(super) fn run(a: &PropagateArgs) -> Result<()> {
    let seq = open_sequence(&a.scene)?;
    let mut keyframes = BTreeMap::new();
    for (f, p) in &a.keyframes {
        keyframes.insert(*f, read_label_png(p)?);
    }
    let mut params = PropagateParams::preset(a.preset.preset());
    if let Some(w) = a.anchor {
        params.anchor = w;
    }
    if let Some(n) = a.anchor_every {
        params.anchor_every = n;
    }
    if a.key_motion == Some(KeyMotionArg::Dis) {
        params.key_motion = None;
    }
    if let Some(f) = a.matching {
        params.key_features = match f {
            MatchArg::Luma => MatchFeatures::Luma,
            MatchArg::ShadingFree => MatchFeatures::ShadingFree,
        };
    }
    let preset = format!("{:?}", a.preset).to_lowercase();
    let (results, report) = crate::report::propagation::run(
        &a.scene.display().to_string(),
        &seq,
        &keyframes,
        &preset,
        &params,
        a.score,
        a.top_out.as_deref(),
    )?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    for (f, r) in results.iter().enumerate() {
        write_label_png(&a.out.join(format!("frame_{f:04}.png")), &r.labels)?;
    }
    if a.score {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "wrote {} label maps to {} ({:.1} ms/frame)",
            report.frames,
            a.out.display(),
            report.ms_per_frame
        );
    }
    Ok(())
}
