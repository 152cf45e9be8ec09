//! The steps of an atomic, incremental save: plan which label maps to
//! write (those whose digest changed), write them and the JSON through
//! temporary files, commit by renaming the JSON, then clean up what the
//! slot no longer references.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::Path;

use rayon::prelude::*;

use super::{
    FORMAT, FrameEntry, ProjectData, ProjectError, ProjectFile, Slot, VERSION, check_confidence,
    check_format, check_header, check_map, material_ids, parse, read_header, remove_recovery,
};
use crate::labels::{LabelMap, write_label_png};

/// Name of a frame's label file of one generation.
pub(super) fn label_name(frame: usize, generation: u64) -> String {
    format!("frame_{frame:04}.g{generation}.png")
}

/// True for names this module writes into a label folder (label files and
/// their temporaries); anything else there is the artist's and is kept.
fn is_ours(name: &str) -> bool {
    name.starts_with("frame_") && (name.ends_with(".png") || name.ends_with(".png.tmp"))
}

fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
}

/// Makes completed renames in `dir` durable. Only POSIX systems can open a
/// folder to sync it, and a failure only weakens durability, never the
/// old-or-new guarantee, so it is not an error.
fn sync_dir(dir: &Path) {
    #[cfg(unix)]
    if let Ok(f) = std::fs::File::open(dir) {
        let _ = f.sync_all();
    }
    #[cfg(not(unix))]
    let _ = dir;
}

/// Writes `bytes` to the temporary file `tmp` and syncs it to disk.
fn write_json_tmp(tmp: &Path, bytes: &[u8]) -> Result<(), ProjectError> {
    let io = |cause| ProjectError::Io {
        path: tmp.to_path_buf(),
        cause,
    };
    let mut f = std::fs::File::create(tmp).map_err(io)?;
    f.write_all(bytes).map_err(io)?;
    f.sync_all().map_err(io)
}

/// Writes a label map to `tmp` and syncs it to disk.
fn write_label_tmp(tmp: &Path, map: &LabelMap) -> Result<(), ProjectError> {
    write_label_png(tmp, map)?;
    // write_label_png does not sync; reopen for writing, which every
    // platform accepts for a sync.
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(tmp)
        .map_err(|cause| ProjectError::Io {
            path: tmp.to_path_buf(),
            cause,
        })?;
    f.sync_all().map_err(|cause| ProjectError::Io {
        path: tmp.to_path_buf(),
        cause,
    })
}

fn rename(from: &Path, to: &Path) -> Result<(), ProjectError> {
    std::fs::rename(from, to).map_err(|cause| ProjectError::Io {
        path: to.to_path_buf(),
        cause,
    })
}

/// Counts save steps so tests can stop a save after any of them, as a kill
/// would.
struct Steps(Option<usize>);

impl Steps {
    /// True when the next step may run.
    fn go(&mut self) -> bool {
        match &mut self.0 {
            None => true,
            Some(0) => false,
            Some(n) => {
                *n -= 1;
                true
            }
        }
    }
}

/// One frame's label file in a save.
struct Planned {
    frame: usize,
    keyframe: bool,
    /// File name inside the slot's folder.
    name: String,
    /// False when an earlier save's file with the same texels is kept.
    write: bool,
    digest: String,
}

/// A digest of a label map's size and texels (64-bit, hexadecimal): equal
/// maps give equal digests, and a change of any texel changes it but for
/// chance collisions (about 2⁻⁶⁴). It only decides whether a file is
/// rewritten, so it need not resist deliberate collisions.
#[must_use]
pub fn label_digest(map: &LabelMap) -> String {
    const K: u64 = 0x9e37_79b9_7f4a_7c15;
    let mix = |h: u64, v: u64| (h ^ v).wrapping_mul(K).rotate_left(29);
    let mut h = mix(
        mix(0x6676_7631, u64::from(map.width)),
        u64::from(map.height),
    );
    let words = map.ids.chunks_exact(8);
    let tail = words.remainder();
    for w in words {
        let mut b = [0u8; 8];
        b.copy_from_slice(w);
        h = mix(h, u64::from_le_bytes(b));
    }
    let mut b = [0u8; 8];
    b[..tail.len()].copy_from_slice(tail);
    h = mix(mix(h, u64::from_le_bytes(b)), map.ids.len() as u64);
    format!("{h:016x}")
}

/// The label files the slot's JSON references now, by frame: (digest,
/// file name), for entries that have a digest and whose file is present.
fn previous_files(json: &Path, folder: &Path, slot: Slot) -> BTreeMap<usize, (String, String)> {
    let Ok(bytes) = std::fs::read(json) else {
        return BTreeMap::new();
    };
    let Ok(file) = parse(json, &bytes) else {
        return BTreeMap::new();
    };
    let prefix = format!("{}/", slot.folder());
    file.frames
        .into_iter()
        .filter_map(|f| {
            let name = f.labels.strip_prefix(&prefix)?.to_string();
            let digest = f.digest?;
            let ok = is_ours(&name) && !name.contains('/') && folder.join(&name).is_file();
            ok.then_some((f.frame, (digest, name)))
        })
        .collect()
}

/// [`save`], stopping before step `stop_after` (counted from 0) when given;
/// returns whether it ran to the end.
pub(super) fn save_steps(
    dir: &Path,
    data: &ProjectData,
    slot: Slot,
    stop_after: Option<usize>,
) -> Result<bool, ProjectError> {
    let mut steps = Steps(stop_after);
    let json_path = dir.join(slot.json());
    let folder = dir.join(slot.folder());

    // Validate everything before writing anything.
    let probe = ProjectFile {
        format: FORMAT.into(),
        version: VERSION,
        scene: data.scene.clone(),
        uv_size: data.uv_size,
        generation: 0,
        materials: data.materials.clone(),
        frames: Vec::new(),
        settings: data.settings.clone(),
        view: data.view.clone(),
        relight: data.relight.clone(),
        saved_at_unix_ms: 0,
    };
    check_header(&json_path, &probe)?;
    let ids = material_ids(&data.materials);
    for (&frame, (map, _)) in &data.labels {
        check_map(&json_path, frame, map, data.uv_size, &ids)?;
    }
    // A confidence is stored with its frame's entry: one of a frame
    // without a label map describes labels that are gone, and is not saved.
    for (&frame, &c) in &data.confidence {
        if data.labels.contains_key(&frame) {
            check_confidence(&json_path, frame, c)?;
        }
    }

    let main = read_header(&dir.join(Slot::Main.json()));
    if slot == Slot::Main
        && let Some(h) = &main
    {
        check_format(&dir.join(Slot::Main.json()), h)?;
    }
    let own = match slot {
        Slot::Main => main.as_ref().and_then(|h| h.generation),
        Slot::Recovery => read_header(&json_path).and_then(|h| h.generation),
    };
    let generation = own.unwrap_or(0).saturating_add(1);
    // Saves must be ordered by time even within one millisecond (and with a
    // clock set back): recovery_available compares these stamps.
    let stamps = [Slot::Main, Slot::Recovery].map(|s| {
        read_header(&dir.join(s.json()))
            .and_then(|h| h.saved_at)
            .map_or(0, |t| t.saturating_add(1))
    });
    let saved_at = stamps.into_iter().fold(now_ms(), u64::max);

    if !steps.go() {
        return Ok(false);
    }
    std::fs::create_dir_all(&folder).map_err(|cause| ProjectError::Io {
        path: folder.clone(),
        cause,
    })?;

    // Maps whose texels are those of a file this slot already references
    // keep that file: a save writes only what changed since the last one.
    let previous = previous_files(&json_path, &folder, slot);
    let plan: Vec<Planned> = data
        .labels
        .par_iter()
        .map(|(&frame, (map, keyframe))| {
            let digest = label_digest(map);
            let kept = previous
                .get(&frame)
                .filter(|(d, _)| *d == digest)
                .map(|(_, name)| name.clone());
            Planned {
                frame,
                keyframe: *keyframe,
                write: kept.is_none(),
                name: kept.unwrap_or_else(|| label_name(frame, generation)),
                digest,
            }
        })
        .collect();
    // Encoding the PNGs is the slow part of a save; do it in parallel. The
    // temporaries are referenced by nothing, so any subset of them written
    // is as harmless as none.
    if !steps.go() {
        return Ok(false);
    }
    plan.par_iter()
        .filter(|p| p.write)
        .map(|p| {
            let map = &data.labels[&p.frame].0;
            write_label_tmp(&folder.join(format!("{}.tmp", p.name)), map)
        })
        .collect::<Result<(), ProjectError>>()?;
    for p in plan.iter().filter(|p| p.write) {
        if !steps.go() {
            return Ok(false);
        }
        rename(
            &folder.join(format!("{}.tmp", p.name)),
            &folder.join(&p.name),
        )?;
    }
    sync_dir(&folder);

    let file = ProjectFile {
        generation,
        frames: plan
            .iter()
            .map(|p| FrameEntry {
                frame: p.frame,
                keyframe: p.keyframe,
                labels: format!("{}/{}", slot.folder(), p.name),
                confidence: data.confidence.get(&p.frame).copied(),
                digest: Some(p.digest.clone()),
            })
            .collect(),
        saved_at_unix_ms: saved_at,
        ..probe
    };
    let text = serde_json::to_vec_pretty(&file).map_err(|e| ProjectError::Json {
        path: json_path.clone(),
        message: e.to_string(),
    })?;
    let tmp = dir.join(format!("{}.tmp", slot.json()));
    if !steps.go() {
        return Ok(false);
    }
    write_json_tmp(&tmp, &text)?;
    if !steps.go() {
        return Ok(false);
    }
    // The commit point.
    rename(&tmp, &json_path)?;
    sync_dir(dir);

    // Clean-up is best effort: the save is committed, and whatever is left
    // over is unreferenced and removed by the next save.
    if slot == Slot::Main {
        if !steps.go() {
            return Ok(false);
        }
        let _ = remove_recovery(dir);
    }
    let keep: BTreeSet<&str> = plan.iter().map(|p| p.name.as_str()).collect();
    if let Ok(entries) = std::fs::read_dir(&folder) {
        for entry in entries.flatten() {
            let name = entry.file_name();
            let Some(name) = name.to_str() else {
                continue;
            };
            if is_ours(name) && !keep.contains(name) {
                if !steps.go() {
                    return Ok(false);
                }
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    Ok(true)
}
