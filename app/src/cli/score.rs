//! `fvv score`: a folder of label maps (from any method) scored against a
//! scene's ground truth with the scoring of `fvv propagate --score`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::report::propagation::score_folder;

/// `fvv score`.
#[derive(Debug, Args)]
pub struct ScoreArgs {
    /// Scene folder or its scene.json (with `labels_uv`).
    pub scene: PathBuf,
    /// Folder of label maps, frame_NNNN.png for every frame (palette
    /// indices or 8-bit grey, 0 = none), at the truth's size.
    #[arg(long)]
    pub labels: PathBuf,
    /// Print one JSON object: `scene`, `frames`, `scores` (`last_frame`,
    /// `mean`, `per_frame`).
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(a: &ScoreArgs) -> Result<()> {
    let r = score_folder(&a.scene, &a.labels)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "{} against {} ({} frames, boundary tolerance {} texels)",
        r.labels, r.scene, r.frames, r.boundary_tolerance
    );
    println!(
        "mean: mIoU {:.4}, boundary F {:.4}",
        r.scores.mean.miou, r.scores.mean.boundary_f
    );
    if let Some(l) = &r.scores.last_frame {
        println!(
            "last frame {}: mIoU {:.4}, boundary F {:.4}",
            l.frame, l.miou, l.boundary_f
        );
        for (id, iou) in &l.per_material {
            println!("  material {id}: IoU {iou:.4}");
        }
    }
    Ok(())
}
