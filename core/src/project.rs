//! Project files of the material-segmentation editor ("studio").
//!
//! A project is a folder:
//!
//! ```text
//! <project>/project.json                 the project (format "fvv-project", version 1)
//! <project>/labels/frame_NNNN.gG.png     label map of frame NNNN written by save generation G
//! <project>/recovery.json                autosave (same schema), present only when there are
//!                                        unsaved changes newer than project.json
//! <project>/recovery/frame_NNNN.gG.png   label maps of the autosave
//! ```
//!
//! `NNNN` is the frame number, zero-padded to at least four digits; `G` is
//! the `generation` of the JSON file that references it. Label maps are
//! 8-bit indexed PNGs whose palette index is the material id
//! ([`crate::labels::write_label_png`]); the palette is only a preview.
//!
//! `project.json` (and `recovery.json`) is a JSON object:
//!
//! | field | meaning |
//! |---|---|
//! | `format` | always `"fvv-project"` |
//! | `version` | format version, 1; a newer version is refused, never guessed at |
//! | `scene` | the scene folder, relative to the project folder, `/` separators (absolute when no relative path exists, e.g. another drive) |
//! | `uv_size` | side of every (square) label map, in texels |
//! | `generation` | counts saves; names this save's label files |
//! | `materials` | `[{ "id": 1..=255, "name", "colour": [r, g, b], "visible", "locked" }]` in display order; ids unique |
//! | `frames` | `[{ "frame", "keyframe", "labels": path relative to the project folder, "confidence" }]` sorted by frame; `confidence` (0..=1, how sure label propagation was of the frame) is optional and absent on frames never propagated |
//! | `settings` | `{ "overlay_opacity", "brush_radius", "brush_hardness", "fill_tolerance", "snap_tolerance" }`; optional, and a missing field takes its default (0.5, 12, 0.8, 0.08, 0.1) |
//! | `view` | `{ "frame", "zoom", "pan": [x, y], "orbit_yaw", "orbit_pitch", "orbit_distance" }`; optional, a missing field is 0 |
//! | `saved_at_unix_ms` | when it was written (milliseconds since 1970); later saves always have larger values |
//!
//! Every label id in a map is 0 (none) or one of `materials`' ids, and every
//! number is finite. For example:
//!
//! ```json
//! {
//!   "format": "fvv-project", "version": 1, "scene": "../captures/take1",
//!   "uv_size": 2048, "generation": 7,
//!   "materials": [{ "id": 1, "name": "skin", "colour": [255, 170, 120], "visible": true, "locked": false }],
//!   "frames": [{ "frame": 0, "keyframe": true, "labels": "labels/frame_0000.g7.png" }],
//!   "settings": { "overlay_opacity": 0.5, "brush_radius": 12.0, "brush_hardness": 0.8,
//!                 "fill_tolerance": 0.08, "snap_tolerance": 0.1 },
//!   "view": { "frame": 0, "zoom": 1.0, "pan": [0.0, 0.0], "orbit_yaw": 0.0,
//!             "orbit_pitch": 0.0, "orbit_distance": 3.0 },
//!   "saved_at_unix_ms": 1767225600000
//! }
//! ```
//!
//! Saving is atomic: a crash or kill at any point leaves the previous save
//! intact and loadable. A save writes every label map under a new
//! generation's names (each through a `.tmp` file, fsynced, then renamed),
//! then the JSON the same way; renaming the JSON over the old one is the
//! commit point. Only then are the previous generation's label files
//! deleted, and a main save also removes the autosave, which it supersedes.
//! The autosave slot uses the same scheme under `recovery.json` and
//! `recovery/` and never touches `project.json` or `labels/`.
//!
//! Files ending in `.tmp` are leftovers of an interrupted save; the next
//! save removes them, as it does unreferenced `frame_*.png` files. Other
//! files in the folders are left alone.
//!
//! This module depends on [`crate::labels`], serde and rayon only; it
//! knows nothing of egui.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::labels::{LabelError, LabelMap, read_label_png, write_label_png};

/// The format name in `project.json`.
pub const FORMAT: &str = "fvv-project";
/// The newest format version this build writes and reads.
pub const VERSION: u32 = 1;

/// One material of the project.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaterialEntry {
    /// Label id, 1..=255 (0 means "no material" and is never listed).
    pub id: u8,
    /// Name shown to the artist.
    pub name: String,
    /// Overlay colour (sRGB).
    pub colour: [u8; 3],
    /// Shown in the overlay.
    pub visible: bool,
    /// Protected from every edit.
    pub locked: bool,
}

/// One frame's label map in the JSON file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameEntry {
    /// Frame number.
    pub frame: usize,
    /// Painted by the artist (true) rather than propagated.
    pub keyframe: bool,
    /// The label PNG, relative to the project folder, `/` separators.
    pub labels: String,
    /// Propagation's confidence in these labels, 0..=1; absent when the
    /// frame was never propagated (files without it stay loadable).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f32>,
    /// Digest of the label map's texels ([`label_digest`]); a later save
    /// of the same slot keeps the file of a map whose digest is unchanged
    /// instead of writing it again. Absent in older files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub digest: Option<String>,
}

/// Where the artist last looked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct ViewState {
    /// Current frame.
    pub frame: usize,
    /// UV canvas zoom.
    pub zoom: f32,
    /// UV canvas pan, texels.
    pub pan: [f32; 2],
    /// 3D view orbit yaw, radians.
    pub orbit_yaw: f32,
    /// 3D view orbit pitch, radians.
    pub orbit_pitch: f32,
    /// 3D view orbit distance, scene units.
    pub orbit_distance: f32,
}

/// Editor settings stored with the project.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    /// Overlay opacity, 0..=1. Default 0.5.
    pub overlay_opacity: f32,
    /// Brush radius, texels. Default 12.
    pub brush_radius: f32,
    /// Brush hardness, 0..=1. Default 0.8.
    pub brush_hardness: f32,
    /// Flood fill colour tolerance, 0..=1. Default 0.08.
    pub fill_tolerance: f32,
    /// Edge-snapping brush colour tolerance, 0..=1. Default 0.1.
    pub snap_tolerance: f32,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            overlay_opacity: 0.5,
            brush_radius: 12.0,
            brush_hardness: 0.8,
            fill_tolerance: 0.08,
            snap_tolerance: 0.1,
        }
    }
}

/// The JSON file (`project.json` or `recovery.json`), as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProjectFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// Format version.
    pub version: u32,
    /// Scene folder relative to the project folder, `/` separators.
    pub scene: String,
    /// Side of every label map.
    pub uv_size: u32,
    /// Save generation; names the label files.
    pub generation: u64,
    /// Materials in display order.
    pub materials: Vec<MaterialEntry>,
    /// Frames with a label map, sorted by frame.
    pub frames: Vec<FrameEntry>,
    /// Editor settings.
    #[serde(default)]
    pub settings: Settings,
    /// Last view.
    #[serde(default)]
    pub view: ViewState,
    /// Milliseconds since the Unix epoch when written.
    pub saved_at_unix_ms: u64,
}

/// A project in memory: what a save writes and a load returns.
#[derive(Debug, Clone, PartialEq)]
pub struct ProjectData {
    /// Scene folder relative to the project folder, `/` separators.
    pub scene: String,
    /// Side of every label map.
    pub uv_size: u32,
    /// Materials in display order.
    pub materials: Vec<MaterialEntry>,
    /// Label map and keyframe flag per frame. Maps are shared, so a
    /// snapshot of the project (for a save on another thread) costs no
    /// copy; change one through [`Arc::make_mut`].
    pub labels: BTreeMap<usize, (Arc<LabelMap>, bool)>,
    /// Propagation's confidence (0..=1) per frame, for frames whose labels
    /// it produced; saved only for frames that are keys of `labels`.
    pub confidence: BTreeMap<usize, f32>,
    /// Editor settings.
    pub settings: Settings,
    /// Last view.
    pub view: ViewState,
}

/// Why a project could not be saved or loaded.
#[derive(Debug, Error)]
pub enum ProjectError {
    /// File system error.
    #[error("{path}: {cause}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// The JSON is malformed or does not follow the schema.
    #[error("{path}: not a readable project file: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// The JSON is some other kind of file.
    #[error("{path}: not an fvv project (format is {found_format}, expected \"{FORMAT}\")")]
    NotAProject {
        /// The file.
        path: PathBuf,
        /// The `format` found, as JSON text (`none` when missing).
        found_format: String,
    },
    /// Written by a newer build.
    #[error(
        "{path}: project format version {version} was written by a newer fvv; \
         this build reads versions up to {supported}, so open it with a newer fvv"
    )]
    NewerVersion {
        /// The file.
        path: PathBuf,
        /// The version found.
        version: u64,
        /// The newest version this build reads.
        supported: u32,
    },
    /// The project is inconsistent: duplicate material ids, id 0 used, a
    /// label map of the wrong size, a missing label file, a label id that is
    /// no material, a non-finite setting.
    #[error("{path}: {message}")]
    Invalid {
        /// The file at fault (the JSON, or the label map).
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A label map could not be read or written.
    #[error(transparent)]
    Labels(#[from] LabelError),
}

/// Which of a project's two saves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// `project.json` and `labels/`: the artist's explicit save.
    Main,
    /// `recovery.json` and `recovery/`: the autosave.
    Recovery,
}

impl Slot {
    fn json(self) -> &'static str {
        match self {
            Slot::Main => "project.json",
            Slot::Recovery => "recovery.json",
        }
    }

    fn folder(self) -> &'static str {
        match self {
            Slot::Main => "labels",
            Slot::Recovery => "recovery",
        }
    }
}

/// Saves `data` into the project folder `dir` (created when missing).
///
/// Refuses (with [`ProjectError::Invalid`]) what a load would refuse, so a
/// save never writes a project that cannot be opened again. A main save
/// over a `project.json` of another format or a newer version is refused
/// too, rather than destroying it.
///
/// Saves (and [`discard_recovery`]) within one process run one at a time, so
/// an autosave on a worker thread and an explicit save cannot interleave
/// their steps. Call it from an ordinary thread, not from inside a rayon
/// task: it uses rayon while holding that lock.
pub fn save(dir: &Path, data: &ProjectData, slot: Slot) -> Result<(), ProjectError> {
    let _one_at_a_time = save_lock();
    save_steps(dir, data, slot, None).map(|_| ())
}

/// Serialises saves: a main save removes `recovery/`, which an autosave
/// running at the same moment would be writing into.
fn save_lock() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    // The lock guards no data, so a panic while it was held leaves nothing
    // inconsistent behind.
    LOCK.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Loads a project's main save or autosave; any unreadable label map is
/// an error (see [`load_salvaging`] to open the rest).
pub fn load(dir: &Path, slot: Slot) -> Result<ProjectData, ProjectError> {
    let (data, damaged) = load_salvaging(dir, slot)?;
    match damaged.into_iter().next() {
        Some(d) => Err(d.error),
        None => Ok(data),
    }
}

/// A frame whose label map could not be used.
#[derive(Debug)]
pub struct DamagedFrame {
    /// The frame.
    pub frame: usize,
    /// Whether the artist painted it (a keyframe).
    pub keyframe: bool,
    /// Its label file, absolute.
    pub file: PathBuf,
    /// Why it could not be used.
    pub error: ProjectError,
}

/// Loads a project's main save or autosave, leaving out the frames whose
/// label map is missing, unreadable or inconsistent with the project (a
/// wrong size, an id that is no material): they are returned apart, with
/// the reason, so the rest of the project opens. Errors of the project
/// file itself are still errors.
pub fn load_salvaging(
    dir: &Path,
    slot: Slot,
) -> Result<(ProjectData, Vec<DamagedFrame>), ProjectError> {
    let path = dir.join(slot.json());
    let bytes = std::fs::read(&path).map_err(|cause| ProjectError::Io {
        path: path.clone(),
        cause,
    })?;
    let file = parse(&path, &bytes)?;
    check_header(&path, &file)?;
    let mut seen = BTreeSet::new();
    for f in &file.frames {
        if !seen.insert(f.frame) {
            return Err(invalid(&path, format!("frame {} is listed twice", f.frame)));
        }
    }
    let mut confidence = BTreeMap::new();
    for f in &file.frames {
        if let Some(c) = f.confidence {
            check_confidence(&path, f.frame, c)?;
            confidence.insert(f.frame, c);
        }
    }
    let ids = material_ids(&file.materials);
    // Label paths that leave the project are an error of the project file.
    let paths = file
        .frames
        .iter()
        .map(|f| label_path(dir, &path, &f.labels))
        .collect::<Result<Vec<_>, _>>()?;
    let maps: Vec<Result<LabelMap, ProjectError>> = file
        .frames
        .par_iter()
        .zip(&paths)
        .map(|(f, full)| {
            if !full.is_file() {
                return Err(invalid(
                    full,
                    format!(
                        "label map of frame {} is missing (listed in {})",
                        f.frame,
                        slot.json()
                    ),
                ));
            }
            let map = read_label_png(full)?;
            check_map(full, f.frame, &map, file.uv_size, &ids)?;
            Ok(map)
        })
        .collect();
    let mut labels = BTreeMap::new();
    let mut damaged = Vec::new();
    // In frame order, so the first error reported is always the first
    // frame's, whatever thread finished first.
    for ((f, full), map) in file.frames.iter().zip(paths).zip(maps) {
        match map {
            Ok(m) => {
                labels.insert(f.frame, (Arc::new(m), f.keyframe));
            }
            Err(error) => {
                confidence.remove(&f.frame);
                damaged.push(DamagedFrame {
                    frame: f.frame,
                    keyframe: f.keyframe,
                    file: full,
                    error,
                });
            }
        }
    }
    Ok((
        ProjectData {
            scene: file.scene,
            uv_size: file.uv_size,
            materials: file.materials,
            labels,
            confidence,
            settings: file.settings,
            view: file.view,
        },
        damaged,
    ))
}

/// Copies a damaged frame's label file into `<project>/damaged/`, which
/// saves never touch, so whatever it still holds survives the next save
/// (which no longer references it). Returns the copy's path.
pub fn keep_damaged(dir: &Path, slot: Slot, d: &DamagedFrame) -> Result<PathBuf, ProjectError> {
    let folder = dir.join("damaged");
    let io = |path: PathBuf| move |cause| ProjectError::Io { path, cause };
    std::fs::create_dir_all(&folder).map_err(io(folder.clone()))?;
    let name = d.file.file_name().map_or_else(
        || format!("frame_{:04}.png", d.frame),
        |n| n.to_string_lossy().into_owned(),
    );
    let to = folder.join(format!("{}-{name}", slot.folder()));
    std::fs::copy(&d.file, &to).map_err(io(to.clone()))?;
    Ok(to)
}

/// Some(saved_at_unix_ms of recovery.json) when a recovery exists that is
/// newer than project.json (or project.json is missing or unreadable).
#[must_use]
pub fn recovery_available(dir: &Path) -> Option<u64> {
    let rec = read_header(&dir.join(Slot::Recovery.json()))?.saved_at?;
    match read_header(&dir.join(Slot::Main.json())).and_then(|h| h.saved_at) {
        Some(main) if main >= rec => None,
        _ => Some(rec),
    }
}

/// Deletes the autosave (`recovery.json`, then `recovery/`); nothing to do
/// when there is none.
pub fn discard_recovery(dir: &Path) -> Result<(), ProjectError> {
    let _one_at_a_time = save_lock();
    remove_recovery(dir)
}

fn remove_recovery(dir: &Path) -> Result<(), ProjectError> {
    let io = |path: PathBuf| move |cause: std::io::Error| ProjectError::Io { path, cause };
    // The JSON first: once it is gone no recovery is offered, whatever
    // happens to the folder.
    let json = dir.join(Slot::Recovery.json());
    match std::fs::remove_file(&json) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io(json)(e)),
        _ => {}
    }
    let folder = dir.join(Slot::Recovery.folder());
    match std::fs::remove_dir_all(&folder) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(io(folder)(e)),
        _ => Ok(()),
    }
}

/// Path of a scene folder relative to a project folder ('/' separators).
///
/// Symbolic links are resolved as far as the paths exist, so either folder
/// may not exist yet. When no relative path exists (another drive) the
/// scene's absolute path is returned; names that are not UTF-8 are stored
/// lossily.
#[must_use]
pub fn relative_scene_path(project_dir: &Path, scene_dir: &Path) -> String {
    let p = normalize(project_dir);
    let s = normalize(scene_dir);
    let pc: Vec<Component> = p.components().collect();
    let sc: Vec<Component> = s.components().collect();
    let common = pc.iter().zip(&sc).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return s.to_string_lossy().replace('\\', "/");
    }
    let mut parts: Vec<String> = vec!["..".into(); pc.len() - common];
    parts.extend(
        sc[common..]
            .iter()
            .map(|c| c.as_os_str().to_string_lossy().into_owned()),
    );
    if parts.is_empty() {
        ".".into()
    } else {
        parts.join("/")
    }
}

/// The scene folder named by a stored relative (or absolute) path.
#[must_use]
pub fn resolve_scene_path(project_dir: &Path, rel: &str) -> PathBuf {
    if Path::new(rel).is_absolute() {
        return PathBuf::from(rel);
    }
    // `..` stays a path component rather than being folded away lexically:
    // the relative path was computed on resolved links, so the file
    // system's `..` is the right one.
    let mut out = project_dir.to_path_buf();
    for part in rel.split('/').filter(|p| !p.is_empty() && *p != ".") {
        out.push(part);
    }
    out
}

/// An absolute path with links resolved as far as it exists and `.`/`..`
/// folded in the part that does not.
fn normalize(path: &Path) -> PathBuf {
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    // A `..` after a missing folder cannot be resolved on disk; only then
    // is the whole path folded lexically before resolving what exists.
    resolve_existing(&abs)
        .or_else(|| resolve_existing(&fold(&abs)))
        .unwrap_or_else(|| fold(&abs))
}

/// The longest existing ancestor of `path` with links resolved, followed by
/// the rest; None when a `..` follows a missing folder.
fn resolve_existing(path: &Path) -> Option<PathBuf> {
    let mut existing = path;
    let mut rest = Vec::new();
    loop {
        if let Ok(mut c) = existing.canonicalize() {
            c.extend(rest.iter().rev());
            return Some(c);
        }
        rest.push(existing.file_name()?.to_owned());
        existing = existing.parent()?;
    }
}

/// Folds `.` and `..` lexically.
fn fold(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}

fn invalid(path: &Path, message: String) -> ProjectError {
    ProjectError::Invalid {
        path: path.to_path_buf(),
        message,
    }
}

/// The fields of a JSON file needed before trusting its schema.
struct Header {
    format: Option<serde_json::Value>,
    version: Option<u64>,
    generation: Option<u64>,
    saved_at: Option<u64>,
}

fn header_of(v: &serde_json::Value) -> Header {
    Header {
        format: v.get("format").cloned(),
        version: v.get("version").and_then(serde_json::Value::as_u64),
        generation: v.get("generation").and_then(serde_json::Value::as_u64),
        saved_at: v
            .get("saved_at_unix_ms")
            .and_then(serde_json::Value::as_u64),
    }
}

/// The header of a JSON file, None when it is missing or not JSON.
fn read_header(path: &Path) -> Option<Header> {
    let bytes = std::fs::read(path).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&bytes).ok()?;
    Some(header_of(&v))
}

/// Refuses other formats and newer versions, before the schema is applied
/// (a newer version may have another schema; the artist must hear "newer
/// version", not a parse error).
fn check_format(path: &Path, h: &Header) -> Result<(), ProjectError> {
    if h.format.as_ref().and_then(serde_json::Value::as_str) != Some(FORMAT) {
        return Err(ProjectError::NotAProject {
            path: path.to_path_buf(),
            found_format: h
                .format
                .as_ref()
                .map_or_else(|| "none".into(), ToString::to_string),
        });
    }
    match h.version {
        Some(v) if v > u64::from(VERSION) => Err(ProjectError::NewerVersion {
            path: path.to_path_buf(),
            version: v,
            supported: VERSION,
        }),
        Some(v) if v >= 1 => Ok(()),
        _ => Err(ProjectError::Json {
            path: path.to_path_buf(),
            message: "`version` must be a positive integer".into(),
        }),
    }
}

fn parse(path: &Path, bytes: &[u8]) -> Result<ProjectFile, ProjectError> {
    let json = |e: serde_json::Error| ProjectError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let v: serde_json::Value = serde_json::from_slice(bytes).map_err(json)?;
    check_format(path, &header_of(&v))?;
    serde_json::from_value(v).map_err(json)
}

fn material_ids(materials: &[MaterialEntry]) -> [bool; 256] {
    let mut ids = [false; 256];
    ids[0] = true;
    for m in materials {
        ids[m.id as usize] = true;
    }
    ids
}

/// Checks what the JSON alone can tell: uv size, materials, finite numbers.
fn check_header(path: &Path, f: &ProjectFile) -> Result<(), ProjectError> {
    if f.uv_size == 0 {
        return Err(invalid(path, "uv_size must be at least 1".into()));
    }
    let mut seen = [false; 256];
    for m in &f.materials {
        if m.id == 0 {
            return Err(invalid(
                path,
                format!("material {:?} uses id 0, which means no material", m.name),
            ));
        }
        if std::mem::replace(&mut seen[m.id as usize], true) {
            return Err(invalid(path, format!("material id {} is used twice", m.id)));
        }
    }
    let s = &f.settings;
    let v = &f.view;
    let numbers = [
        ("settings.overlay_opacity", s.overlay_opacity),
        ("settings.brush_radius", s.brush_radius),
        ("settings.brush_hardness", s.brush_hardness),
        ("settings.fill_tolerance", s.fill_tolerance),
        ("settings.snap_tolerance", s.snap_tolerance),
        ("view.zoom", v.zoom),
        ("view.pan[0]", v.pan[0]),
        ("view.pan[1]", v.pan[1]),
        ("view.orbit_yaw", v.orbit_yaw),
        ("view.orbit_pitch", v.orbit_pitch),
        ("view.orbit_distance", v.orbit_distance),
    ];
    // JSON has no NaN or infinity: such a value would be written as null
    // and the file could not be read back.
    if let Some((name, x)) = numbers.iter().find(|(_, x)| !x.is_finite()) {
        return Err(invalid(path, format!("{name} is {x}, not a finite number")));
    }
    Ok(())
}

/// A confidence must be a finite number in 0..=1.
fn check_confidence(path: &Path, frame: usize, c: f32) -> Result<(), ProjectError> {
    if (0.0..=1.0).contains(&c) {
        Ok(())
    } else {
        Err(invalid(
            path,
            format!("confidence of frame {frame} is {c}, not a number in 0..=1"),
        ))
    }
}

/// Checks one label map against the project.
fn check_map(
    path: &Path,
    frame: usize,
    map: &LabelMap,
    uv_size: u32,
    ids: &[bool; 256],
) -> Result<(), ProjectError> {
    if map.width != uv_size
        || map.height != uv_size
        || map.ids.len() != uv_size as usize * uv_size as usize
    {
        return Err(invalid(
            path,
            format!(
                "label map of frame {frame} is {}x{}, the project's uv_size is {uv_size}",
                map.width, map.height
            ),
        ));
    }
    if let Some(&bad) = map.ids.iter().find(|&&id| !ids[id as usize]) {
        return Err(invalid(
            path,
            format!("label map of frame {frame} uses id {bad}, which is no material"),
        ));
    }
    Ok(())
}

/// The file a stored label path names; it must stay inside the project.
fn label_path(dir: &Path, json: &Path, rel: &str) -> Result<PathBuf, ProjectError> {
    let p = Path::new(rel);
    let inside = !rel.is_empty()
        && p.components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
    if !inside {
        return Err(invalid(
            json,
            format!("label path {rel:?} must be relative and inside the project folder"),
        ));
    }
    Ok(resolve_scene_path(dir, rel))
}

/// Name of a frame's label file of one generation.
fn label_name(frame: usize, generation: u64) -> String {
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
fn save_steps(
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn material(id: u8, name: &str) -> MaterialEntry {
        MaterialEntry {
            id,
            name: name.into(),
            colour: crate::labels::palette_colour(id),
            visible: id % 2 == 1,
            locked: id == 2,
        }
    }

    fn map(size: u32, seed: u8, ids: &[u8]) -> LabelMap {
        let mut m = LabelMap::new(size, size);
        for (i, v) in m.ids.iter_mut().enumerate() {
            *v = ids[(i * 7 + seed as usize) % ids.len()];
        }
        m
    }

    /// The label files a slot's JSON references, as `files` lists them.
    fn referenced_files(dir: &Path, slot: Slot) -> BTreeSet<String> {
        let text = std::fs::read_to_string(dir.join(slot.json())).expect("read");
        let f: ProjectFile = serde_json::from_str(&text).expect("schema");
        f.frames.into_iter().map(|e| e.labels).collect()
    }

    fn data(seed: u8) -> ProjectData {
        let mut labels = BTreeMap::new();
        labels.insert(0, (Arc::new(map(6, seed, &[0, 1, 2])), true));
        labels.insert(3, (Arc::new(map(6, seed + 1, &[1, 5])), false));
        labels.insert(12345, (Arc::new(map(6, seed + 2, &[0])), true));
        ProjectData {
            scene: "../scene".into(),
            uv_size: 6,
            materials: vec![
                material(5, "skin"),
                material(1, "cloth"),
                material(2, "hair"),
            ],
            labels,
            confidence: BTreeMap::new(),
            settings: Settings {
                brush_radius: 3.5 + f32::from(seed),
                ..Settings::default()
            },
            view: ViewState {
                frame: 3,
                zoom: 1.25,
                pan: [-3.0, 7.5],
                orbit_yaw: 0.3,
                orbit_pitch: -0.2,
                orbit_distance: 2.5,
            },
        }
    }

    fn files(dir: &Path) -> Vec<String> {
        let mut out = Vec::new();
        for sub in ["", "labels", "recovery"] {
            if let Ok(rd) = std::fs::read_dir(dir.join(sub)) {
                for e in rd.flatten() {
                    if e.path().is_file() {
                        let n = e.file_name().to_string_lossy().into_owned();
                        out.push(if sub.is_empty() {
                            n
                        } else {
                            format!("{sub}/{n}")
                        });
                    }
                }
            }
        }
        out.sort();
        out
    }

    #[test]
    fn save_and_load_round_trip_and_layout() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("proj");
        let d = data(0);
        save(&dir, &d, Slot::Main).expect("save");
        assert_eq!(load(&dir, Slot::Main).expect("load"), d);
        assert_eq!(
            files(&dir),
            [
                "labels/frame_0000.g1.png",
                "labels/frame_0003.g1.png",
                "labels/frame_12345.g1.png",
                "project.json"
            ]
        );
        // The next save is generation 2: it writes the maps that changed
        // under its own names, keeps the file of the one that did not
        // (frame 12345), removes the rest of generation 1's files, and
        // keeps files that are not its own.
        std::fs::write(dir.join("labels/notes.txt"), "mine").expect("write");
        let mut d2 = data(1);
        d2.labels.remove(&3);
        save(&dir, &d2, Slot::Main).expect("save");
        assert_eq!(load(&dir, Slot::Main).expect("load"), d2);
        assert_eq!(
            files(&dir),
            [
                "labels/frame_0000.g2.png",
                "labels/frame_12345.g1.png",
                "labels/notes.txt",
                "project.json"
            ]
        );
        let text = std::fs::read_to_string(dir.join("project.json")).expect("read");
        let f: ProjectFile = serde_json::from_str(&text).expect("schema");
        assert_eq!((f.format.as_str(), f.version, f.generation), (FORMAT, 1, 2));
        assert_eq!(f.frames[1].labels, "labels/frame_12345.g1.png");
        assert_eq!(f.frames[1].digest, Some(label_digest(&d2.labels[&12345].0)));
    }

    #[test]
    fn a_damaged_label_map_leaves_the_rest_loadable() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        let d = data(0);
        save(dir, &d, Slot::Main).expect("save");
        std::fs::write(dir.join("labels/frame_0003.g1.png"), b"not a png").expect("corrupt");
        let e = load(dir, Slot::Main).expect_err("strict load refuses");
        assert!(e.to_string().contains("frame_0003.g1.png"), "{e}");
        let (got, damaged) = load_salvaging(dir, Slot::Main).expect("the rest loads");
        assert_eq!(damaged.len(), 1);
        assert_eq!((damaged[0].frame, damaged[0].keyframe), (3, false));
        assert!(damaged[0].error.to_string().contains("frame_0003.g1.png"));
        let mut want = d.clone();
        want.labels.remove(&3);
        want.confidence.remove(&3);
        assert_eq!(got, want);
        // The damaged file is kept apart, and survives the next save.
        let kept = keep_damaged(dir, Slot::Main, &damaged[0]).expect("kept");
        save(dir, &got, Slot::Main).expect("save");
        assert_eq!(std::fs::read(&kept).expect("copy"), b"not a png");
        assert_eq!(load(dir, Slot::Main).expect("clean now"), want);
        // A wrong-sized map is damage of the frame, not of the project.
        write_label_png(&dir.join("labels/frame_0000.g1.png"), &LabelMap::new(2, 2))
            .expect("write");
        let (_, damaged) = load_salvaging(dir, Slot::Main).expect("loads");
        assert_eq!(damaged.iter().map(|d| d.frame).collect::<Vec<_>>(), vec![0]);
    }

    #[test]
    fn a_save_writes_only_the_maps_that_changed() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        let mut d = data(0);
        save(dir, &d, Slot::Main).expect("save");
        let before = files(dir);
        // Change one texel of frame 3 only.
        let three = Arc::make_mut(&mut d.labels.get_mut(&3).expect("frame 3").0);
        three.ids[0] = if three.ids[0] == 1 { 5 } else { 1 };
        save(dir, &d, Slot::Main).expect("save");
        let after = files(dir);
        assert_eq!(load(dir, Slot::Main).expect("load"), d);
        assert!(after.contains(&"labels/frame_0003.g2.png".to_string()));
        for kept in ["labels/frame_0000.g1.png", "labels/frame_12345.g1.png"] {
            assert!(before.contains(&kept.to_string()) && after.contains(&kept.to_string()));
        }
        assert!(!after.contains(&"labels/frame_0003.g1.png".to_string()));
        // An unchanged map whose file went missing is written again.
        std::fs::remove_file(dir.join("labels/frame_0000.g1.png")).expect("rm");
        save(dir, &d, Slot::Main).expect("save");
        assert!(files(dir).contains(&"labels/frame_0000.g3.png".to_string()));
        assert_eq!(load(dir, Slot::Main).expect("load"), d);
        // Digests tell maps apart by size and by any texel.
        let m = LabelMap::new(4, 2);
        let mut m2 = m.clone();
        m2.ids[7] = 1;
        assert_ne!(label_digest(&m), label_digest(&m2));
        assert_ne!(label_digest(&m), label_digest(&LabelMap::new(2, 4)));
        assert_eq!(label_digest(&m), label_digest(&m.clone()));
    }

    #[test]
    fn recovery_slot_is_separate_and_main_save_supersedes_it() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        assert_eq!(recovery_available(dir), None);
        let (a, b, c) = (data(0), data(1), data(2));
        save(dir, &a, Slot::Main).expect("main");
        let main_bytes = std::fs::read(dir.join("project.json")).expect("read");
        assert_eq!(recovery_available(dir), None);
        save(dir, &b, Slot::Recovery).expect("recovery");
        save(dir, &b, Slot::Recovery).expect("recovery again");
        // The autosave never touches the main save.
        assert_eq!(
            std::fs::read(dir.join("project.json")).expect("read"),
            main_bytes
        );
        assert_eq!(load(dir, Slot::Main).expect("main"), a);
        assert_eq!(load(dir, Slot::Recovery).expect("recovery"), b);
        let stamp = |name: &str| read_header(&dir.join(name)).and_then(|h| h.saved_at);
        let rec = recovery_available(dir).expect("newer recovery");
        assert_eq!(Some(rec), stamp("recovery.json"));
        assert!(rec > stamp("project.json").expect("stamp"));
        // The second autosave of the same maps wrote nothing new.
        assert!(files(dir).contains(&"recovery/frame_0003.g1.png".to_string()));
        assert!(!files(dir).contains(&"recovery/frame_0003.g2.png".to_string()));
        // A main save removes the autosave.
        save(dir, &c, Slot::Main).expect("main");
        assert_eq!(recovery_available(dir), None);
        assert!(!dir.join("recovery.json").exists() && !dir.join("recovery").exists());
        // A recovery without any main save is offered; discarding removes it.
        std::fs::remove_file(dir.join("project.json")).expect("rm");
        save(dir, &b, Slot::Recovery).expect("recovery");
        assert!(recovery_available(dir).is_some());
        discard_recovery(dir).expect("discard");
        assert_eq!(recovery_available(dir), None);
        assert!(!dir.join("recovery").exists());
        discard_recovery(dir).expect("nothing to discard");
        // A recovery older than the main save (a main save killed before its
        // clean-up) is not offered.
        save(dir, &b, Slot::Recovery).expect("recovery");
        let mut old = std::fs::read_to_string(dir.join("recovery.json")).expect("read");
        let r = stamp("recovery.json").expect("stamp");
        old = old.replace(
            &format!("\"saved_at_unix_ms\": {r}"),
            "\"saved_at_unix_ms\": 5",
        );
        std::fs::write(dir.join("recovery.json"), old).expect("write");
        std::fs::write(
            dir.join("project.json"),
            serde_json::json!({"format": FORMAT, "version": 1, "saved_at_unix_ms": 6}).to_string(),
        )
        .expect("write");
        assert_eq!(recovery_available(dir), None);
    }

    /// A kill at any point of a save leaves the old or the new project, never
    /// a broken one, and the slot not saved to is untouched.
    #[test]
    fn interrupted_save_leaves_old_or_new_project() {
        let (a, b, r) = (data(0), data(1), data(2));
        for slot in [Slot::Main, Slot::Recovery] {
            let mut completed = false;
            let mut saw_new = false;
            for k in 0..100 {
                let tmp = tempfile::tempdir().expect("tempdir");
                let dir = tmp.path();
                save(dir, &a, Slot::Main).expect("main");
                save(dir, &r, Slot::Recovery).expect("recovery");
                let old = if slot == Slot::Main { &a } else { &r };
                let done = save_steps(dir, &b, slot, Some(k)).expect("partial save");
                let now = load(dir, slot).expect("loadable after a kill");
                assert!(now == *old || now == b, "step {k}: neither old nor new");
                saw_new |= now == b;
                if slot == Slot::Main {
                    // Once the new main save is committed, the older
                    // autosave is never offered, even before its removal.
                    let offered = recovery_available(dir);
                    if now == b {
                        assert_eq!(offered, None, "step {k}");
                    } else {
                        assert!(offered.is_some(), "step {k}");
                        assert_eq!(load(dir, Slot::Recovery).expect("recovery"), r);
                    }
                } else {
                    assert_eq!(load(dir, Slot::Main).expect("main untouched"), a);
                }
                // The next full save cleans up whatever the kill left.
                save(dir, &b, slot).expect("resave");
                assert_eq!(load(dir, slot).expect("load"), b);
                let referenced = referenced_files(dir, slot);
                let leftovers: Vec<String> = files(dir)
                    .into_iter()
                    .filter(|f| {
                        f.ends_with(".tmp")
                            || (f.starts_with(&format!("{}/", slot.folder()))
                                && !referenced.contains(f))
                    })
                    .collect();
                assert!(leftovers.is_empty(), "step {k}: {leftovers:?}");
                if done {
                    completed = true;
                    assert!(k > 5, "the save has several steps");
                    break;
                }
            }
            assert!(completed && saw_new, "{slot:?}");
        }
    }

    #[test]
    fn newer_version_other_format_and_garbage_are_refused_clearly() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        save(dir, &data(0), Slot::Main).expect("save");
        let good = std::fs::read_to_string(dir.join("project.json")).expect("read");
        // A newer version may have another schema: still NewerVersion.
        std::fs::write(
            dir.join("project.json"),
            r#"{"format":"fvv-project","version":7,"something":"new"}"#,
        )
        .expect("write");
        let e = load(dir, Slot::Main).expect_err("newer");
        assert!(
            matches!(
                e,
                ProjectError::NewerVersion {
                    version: 7,
                    supported: 1,
                    ..
                }
            ),
            "{e:?}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains("version 7") && msg.contains("up to 1"),
            "{msg}"
        );
        // Saving over it is refused rather than destroying it.
        assert!(matches!(
            save(dir, &data(0), Slot::Main),
            Err(ProjectError::NewerVersion { version: 7, .. })
        ));
        std::fs::write(
            dir.join("project.json"),
            r#"{"format":"fvv-layers","version":1}"#,
        )
        .expect("write");
        let e = load(dir, Slot::Main).expect_err("other format");
        assert!(
            matches!(&e, ProjectError::NotAProject { found_format, .. } if found_format == "\"fvv-layers\""),
            "{e:?}"
        );
        std::fs::write(dir.join("project.json"), "{\"format\": \"fvv-pro").expect("write");
        let e = load(dir, Slot::Main).expect_err("garbage");
        assert!(matches!(e, ProjectError::Json { .. }), "{e:?}");
        assert!(e.to_string().contains("project.json"), "{e}");
        std::fs::write(
            dir.join("project.json"),
            good.replace("\"uv_size\"", "\"uv\""),
        )
        .expect("write");
        let e = load(dir, Slot::Main).expect_err("schema");
        assert!(
            matches!(e, ProjectError::Json { .. }) && e.to_string().contains("uv_size"),
            "{e}"
        );
        let e = load(dir, Slot::Recovery).expect_err("no recovery");
        assert!(
            matches!(e, ProjectError::Io { .. }) && e.to_string().contains("recovery.json"),
            "{e}"
        );
    }

    #[test]
    fn inconsistent_projects_are_invalid_with_the_file_named() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        save(dir, &data(0), Slot::Main).expect("save");
        let good = std::fs::read_to_string(dir.join("project.json")).expect("read");
        let expect_invalid = |text: &str, needle: &str| {
            std::fs::write(dir.join("project.json"), text).expect("write");
            let e = load(dir, Slot::Main).expect_err(needle);
            assert!(matches!(e, ProjectError::Invalid { .. }), "{e:?}");
            assert!(e.to_string().contains(needle), "{e} lacks {needle}");
        };
        std::fs::remove_file(dir.join("labels/frame_0003.g1.png")).expect("rm");
        expect_invalid(&good, "frame_0003.g1.png");
        save(dir, &data(0), Slot::Main).expect("save");
        let good = std::fs::read_to_string(dir.join("project.json")).expect("read");
        expect_invalid(
            &good.replace("\"id\": 1,", "\"id\": 5,"),
            "id 5 is used twice",
        );
        expect_invalid(&good.replace("\"id\": 1,", "\"id\": 0,"), "id 0");
        // Frame 0's map uses id 1: without material 1 it is invalid.
        expect_invalid(&good.replace("\"id\": 1,", "\"id\": 9,"), "uses id 1");
        // Unchanged maps kept their generation-1 files; frame 3's, deleted
        // above, was written again.
        expect_invalid(
            &good.replace("\"uv_size\": 6", "\"uv_size\": 8"),
            "frame_0000.g1.png",
        );
        expect_invalid(
            &good.replace("labels/frame_0003.g2.png", "../elsewhere.png"),
            "inside the project",
        );
        std::fs::write(dir.join("project.json"), &good).expect("write");
        assert_eq!(load(dir, Slot::Main).expect("good again"), data(0));

        // Saving refuses what loading would refuse.
        let mut bad = data(0);
        bad.materials.push(material(1, "again"));
        assert!(matches!(
            save(dir, &bad, Slot::Main),
            Err(ProjectError::Invalid { .. })
        ));
        let mut bad = data(0);
        bad.labels.insert(9, (Arc::new(LabelMap::new(5, 6)), false));
        assert!(matches!(
            save(dir, &bad, Slot::Main),
            Err(ProjectError::Invalid { .. })
        ));
        let mut bad = data(0);
        bad.settings.overlay_opacity = f32::NAN;
        assert!(matches!(
            save(dir, &bad, Slot::Recovery),
            Err(ProjectError::Invalid { .. })
        ));
        assert_eq!(load(dir, Slot::Main).expect("untouched"), data(0));
        assert!(!dir.join("recovery.json").exists());
    }

    #[test]
    fn documented_example_follows_the_schema() {
        let src = include_str!("project.rs");
        let doc: String = src
            .lines()
            .filter_map(|l| l.strip_prefix("//!"))
            .map(|l| l.strip_prefix(' ').unwrap_or(l))
            .collect::<Vec<_>>()
            .join("\n");
        let start = doc.find("```json").expect("example") + "```json".len();
        let len = doc[start..].find("```").expect("end of example");
        let path = Path::new("project.json");
        let f = parse(path, &doc.as_bytes()[start..start + len]).expect("example parses");
        check_header(path, &f).expect("example is valid");
        assert_eq!((f.uv_size, f.generation, f.frames.len()), (2048, 7, 1));
        assert_eq!(f.frames[0].labels, format!("labels/{}", label_name(0, 7)));
    }

    #[test]
    fn older_files_without_settings_or_view_load_with_defaults() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        std::fs::write(
            dir.join("project.json"),
            r#"{"format":"fvv-project","version":1,"scene":"s","uv_size":4,"generation":0,
                "materials":[],"frames":[],"settings":{"brush_radius":3.0},"saved_at_unix_ms":1}"#,
        )
        .expect("write");
        let d = load(dir, Slot::Main).expect("load");
        assert_eq!(
            d.settings,
            Settings {
                brush_radius: 3.0,
                ..Settings::default()
            }
        );
        assert_eq!(d.view, ViewState::default());
        assert!(d.labels.is_empty());
    }

    #[test]
    fn confidence_is_optional_per_frame_and_checked() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        let mut d = data(0);
        d.confidence.insert(3, 0.75);
        save(dir, &d, Slot::Main).expect("save");
        assert_eq!(load(dir, Slot::Main).expect("load"), d);
        let text = std::fs::read_to_string(dir.join("project.json")).expect("read");
        let f: ProjectFile = serde_json::from_str(&text).expect("schema");
        let by_frame: Vec<(usize, Option<f32>)> =
            f.frames.iter().map(|e| (e.frame, e.confidence)).collect();
        assert_eq!(by_frame, [(0, None), (3, Some(0.75)), (12345, None)]);
        // Only the frame that has one writes the field.
        assert_eq!(text.matches("\"confidence\"").count(), 1);

        // A file written before confidences existed loads without them.
        let mut v: serde_json::Value = serde_json::from_str(&text).expect("json");
        for e in v["frames"].as_array_mut().expect("frames") {
            e.as_object_mut().expect("entry").remove("confidence");
        }
        std::fs::write(dir.join("project.json"), v.to_string()).expect("write");
        let old = load(dir, Slot::Main).expect("old file loads");
        assert!(old.confidence.is_empty());
        assert_eq!(old.labels, d.labels);

        v["frames"][1]["confidence"] = 1.5.into();
        std::fs::write(dir.join("project.json"), v.to_string()).expect("write");
        let e = load(dir, Slot::Main).expect_err("out of range");
        assert!(e.to_string().contains("confidence of frame 3"), "{e}");

        // A confidence without its label map is not saved; a non-finite
        // one is refused.
        let mut stray = d.clone();
        stray.confidence.insert(7, f32::NAN);
        save(dir, &stray, Slot::Recovery).expect("save");
        assert_eq!(
            load(dir, Slot::Recovery).expect("load").confidence,
            d.confidence
        );
        let mut bad = d.clone();
        bad.confidence.insert(0, f32::NAN);
        assert!(matches!(
            save(dir, &bad, Slot::Recovery),
            Err(ProjectError::Invalid { .. })
        ));
    }

    #[test]
    fn scene_paths_are_relative_and_resolve_back() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path();
        let scene = root.join("captures/take1");
        std::fs::create_dir_all(&scene).expect("mkdir");
        // The project folder need not exist yet.
        let proj = root.join("work/p.fvvproj");
        let rel = relative_scene_path(&proj, &scene);
        assert_eq!(rel, "../../captures/take1");
        std::fs::create_dir_all(&proj).expect("mkdir");
        let back = resolve_scene_path(&proj, &rel);
        assert_eq!(
            back.canonicalize().expect("exists"),
            scene.canonicalize().expect("exists")
        );
        assert_eq!(relative_scene_path(&scene, &scene.join("sub/../x")), "x");
        assert_eq!(relative_scene_path(&scene, &scene), ".");
        assert_eq!(resolve_scene_path(&scene, "."), scene);
        let abs = scene.to_string_lossy().into_owned();
        assert_eq!(resolve_scene_path(&proj, &abs), scene);
    }

    fn finite() -> impl Strategy<Value = f32> {
        prop_oneof![
            -1e6f32..1e6,
            any::<f32>().prop_filter("finite", |x| x.is_finite())
        ]
    }

    fn project() -> impl Strategy<Value = ProjectData> {
        let materials = prop::collection::btree_set(1u8..=255, 0..6).prop_flat_map(|ids| {
            let n = ids.len();
            (
                Just(ids.into_iter().collect::<Vec<u8>>()),
                prop::collection::vec(
                    ("\\PC{0,12}", any::<[u8; 3]>(), any::<bool>(), any::<bool>()),
                    n,
                ),
            )
                .prop_map(|(ids, rest)| {
                    ids.into_iter()
                        .zip(rest)
                        .map(|(id, (name, colour, visible, locked))| MaterialEntry {
                            id,
                            name,
                            colour,
                            visible,
                            locked,
                        })
                        .collect::<Vec<_>>()
                })
                .prop_shuffle()
        });
        (
            materials,
            1u32..6,
            prop::collection::btree_map(0usize..20_000, (any::<u64>(), any::<bool>()), 0..4),
            prop::array::uniform5(finite()),
            (any::<usize>(), prop::array::uniform6(finite())),
            "[a-z./]{0,10}",
        )
            .prop_map(|(materials, uv, frames, s, (frame, v), scene)| {
                let mut palette = vec![0u8];
                palette.extend(materials.iter().map(|m| m.id));
                // Propagated frames carry a confidence; keyframes may not.
                let confidence = frames
                    .iter()
                    .filter(|(_, (_, key))| !key)
                    .map(|(&f, (seed, _))| (f, (seed >> 40) as f32 / (1u64 << 24) as f32))
                    .collect();
                let labels = frames
                    .into_iter()
                    .map(|(f, (seed, key))| {
                        let mut m = LabelMap::new(uv, uv);
                        let mut r = crate::rng::Rng::new(seed);
                        for v in &mut m.ids {
                            *v = palette[r.below(palette.len())];
                        }
                        (f, (Arc::new(m), key))
                    })
                    .collect();
                ProjectData {
                    scene,
                    uv_size: uv,
                    materials,
                    labels,
                    confidence,
                    settings: Settings {
                        overlay_opacity: s[0],
                        brush_radius: s[1],
                        brush_hardness: s[2],
                        fill_tolerance: s[3],
                        snap_tolerance: s[4],
                    },
                    view: ViewState {
                        frame,
                        zoom: v[0],
                        pan: [v[1], v[2]],
                        orbit_yaw: v[3],
                        orbit_pitch: v[4],
                        orbit_distance: v[5],
                    },
                }
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn saves_round_trip_exactly(first in project(), second in project(), slot in prop_oneof![Just(Slot::Main), Just(Slot::Recovery)]) {
            let tmp = tempfile::tempdir().expect("tempdir");
            save(tmp.path(), &first, slot).expect("save");
            prop_assert_eq!(&load(tmp.path(), slot).expect("load"), &first);
            // Overwriting with another project keeps exactly that one.
            save(tmp.path(), &second, slot).expect("save");
            prop_assert_eq!(&load(tmp.path(), slot).expect("load"), &second);
        }
    }
}
