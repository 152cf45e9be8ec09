//! One package of both modes: the layered and the relit export written
//! apart, then merged chunk by chunk into one file (the geometry once),
//! with one manifest that holds both modes.

use std::path::{Path, PathBuf};

use fvv_core::progress::Progress;
use fvv_core::sequence::Sequence;
use fvv_package::{ChunkKind, Package, PackageFile};

use crate::ExportError;
use crate::layered::{ExportReport, LayeredParams, export_layered};
use crate::relit::{RelitParams, export_relit};

/// Copies every chunk of `from` whose kind `keep` accepts into `file`, each
/// read and checked (CRC, KTX2) as it goes.
fn copy_chunks(
    file: &mut PackageFile,
    from: &mut Package<std::io::BufReader<std::fs::File>>,
    keep: impl Fn(ChunkKind) -> bool,
) -> Result<(), ExportError> {
    let entries = from.manifest().chunks.clone();
    for (i, c) in entries.iter().enumerate() {
        if !keep(c.kind) || c.kind == ChunkKind::Unknown {
            continue;
        }
        let bytes = from.read_chunk(i)?;
        match c.kind {
            ChunkKind::CameraMapDeflate => {
                file.add_camera_map(c.frame, c.layer.unwrap_or(0), &bytes)?;
            }
            k if k.is_texture() => {
                file.add_texture(k, c.frame, c.layer, &bytes)?;
            }
            k => {
                file.add_chunk(k, c.frame, &bytes)?;
            }
        }
    }
    Ok(())
}

fn temp(out: &Path, what: &str) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{what}.tmp"));
    out.with_file_name(name)
}

/// Writes `seq` as one package of both modes at `out`. The layered and
/// relit parameters must agree on frames, frame rate and texture size.
/// Returns None when cancelled (nothing is left behind).
pub fn export_both(
    seq: &Sequence,
    out: &Path,
    layered: &LayeredParams,
    relit: &RelitParams,
    progress: &Progress,
) -> Result<Option<ExportReport>, ExportError> {
    if layered.frames != relit.frames
        || layered.uv_size != relit.uv_size
        || layered.frame_rate != relit.frame_rate
    {
        return Err(ExportError::Input(
            "the layered and relit parts must share frames, texture size and frame rate".into(),
        ));
    }
    let (lt, rt) = (temp(out, "layered"), temp(out, "relit"));
    let cleanup = || {
        // Best effort: the parts are scratch files.
        let _ = std::fs::remove_file(&lt);
        let _ = std::fs::remove_file(&rt);
    };
    let result = (|| {
        let Some(lr) = export_layered(seq, &lt, layered, progress)? else {
            return Ok(None);
        };
        let Some(rr) = export_relit(seq, &rt, relit, progress)? else {
            return Ok(None);
        };
        let mut lp = Package::open(&lt)?;
        let mut rp = Package::open(&rt)?;
        let mut manifest = lp.manifest().clone();
        let rm = rp.manifest().clone();
        manifest.modes.relit = true;
        manifest.materials = rm.materials;
        manifest.lights = rm.lights;
        manifest.detail_range = rm.detail_range;
        manifest.skipped.extend(rm.skipped);
        manifest.chunks = Vec::new();
        let mut file = PackageFile::create(out)?;
        copy_chunks(&mut file, &mut lp, |_| true)?;
        copy_chunks(&mut file, &mut rp, |k| {
            matches!(k, ChunkKind::MaterialMap | ChunkKind::DetailMap)
        })?;
        let path = file.finish(manifest)?;
        let bytes = std::fs::metadata(&path)
            .map_err(|e| ExportError::Input(format!("{}: {e}", path.display())))?
            .len();
        let mut by_kind = lr.bytes_by_kind.clone();
        by_kind.extend(
            rr.bytes_by_kind
                .into_iter()
                .filter(|(k, _)| k == "material maps" || k == "detail maps"),
        );
        by_kind.sort();
        let mut skipped = lr.skipped.clone();
        skipped.extend(rr.skipped);
        Ok(Some(ExportReport {
            path,
            bytes,
            bytes_by_kind: by_kind,
            bytes_per_10s: bytes as f64 / lr.frames.max(1) as f64
                * f64::from(layered.frame_rate)
                * 10.0,
            skipped,
            seconds: lr.seconds + rr.seconds,
            detail_clipped_share: rr.detail_clipped_share,
            ..lr
        }))
    })();
    cleanup();
    result
}
