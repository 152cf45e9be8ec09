//! Project files of the material-segmentation editor ("studio").
//!
//! A project is a folder:
//!
//! ```text
//! <project>/project.json                 the project (format "fvv-project", version 2)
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
//! | `version` | format version, 2 (1 is read unchanged: it lacks `relight`); a newer version is refused, never guessed at |
//! | `scene` | the scene folder, relative to the project folder, `/` separators (absolute when no relative path exists, e.g. another drive) |
//! | `uv_size` | side of every (square) label map, in texels, 1 to 16384 |
//! | `generation` | counts saves; names this save's label files |
//! | `materials` | `[{ "id": 1..=255, "name", "colour": [r, g, b], "visible", "locked" }]` in display order; ids unique |
//! | `frames` | `[{ "frame", "keyframe", "labels": path relative to the project folder, "confidence" }]` sorted by frame; `confidence` (0..=1, how sure label propagation was of the frame: the studio stores the mIoU it expected of the frame from its per-texel posteriors) is optional and absent on frames never propagated |
//! | `settings` | `{ "overlay_opacity", "brush_radius", "brush_hardness", "fill_tolerance", "snap_tolerance" }`; optional, and a missing field takes its default (0.5, 12, 0.8, 0.08, 0.1) |
//! | `view` | `{ "frame", "zoom", "pan": [x, y], "orbit_yaw", "orbit_pitch", "orbit_distance" }`; optional, a missing field is 0 |
//! | `relight` | `{ "sigma", "materials": { "<id>": { "kd": [r, g, b], "is", "rho" } }, "capture", "lighting" }`: detail filter σ in texels (default a sixteenth of `uv_size`); per material id the albedo k_d (linear RGB), specular strength i_s and detail weight ρ of Eq. 2, absent until estimated; the capture light's strengths `{ "ambient", "diffuse", "lights" }` once estimated; the preview's lights `{ "ambient", "diffuse", "lights": [{ "direction": [x, y, z], "strength" }] }`. Optional (version 2) |
//! | `saved_at_unix_ms` | when it was written (milliseconds since 1970); later saves always have larger values |
//!
//! Every label id in a map is 0 (none) or one of `materials`' ids, and every
//! number is finite. For example:
//!
//! ```json
//! {
//!   "format": "fvv-project", "version": 2, "scene": "../captures/take1",
//!   "uv_size": 2048, "generation": 7,
//!   "materials": [{ "id": 1, "name": "skin", "colour": [255, 170, 120], "visible": true, "locked": false }],
//!   "frames": [{ "frame": 0, "keyframe": true, "labels": "labels/frame_0000.g7.png" }],
//!   "settings": { "overlay_opacity": 0.5, "brush_radius": 12.0, "brush_hardness": 0.8,
//!                 "fill_tolerance": 0.08, "snap_tolerance": 0.1 },
//!   "view": { "frame": 0, "zoom": 1.0, "pan": [0.0, 0.0], "orbit_yaw": 0.0,
//!             "orbit_pitch": 0.0, "orbit_distance": 3.0 },
//!   "relight": { "sigma": 64.0, "materials": { "1": { "kd": [0.55, 0.32, 0.21], "is": 0.08, "rho": 1.0 } },
//!                "lighting": { "ambient": 0.25, "diffuse": 0.75,
//!                              "lights": [{ "direction": [0.0, 0.707, 0.707], "strength": 1.0 }] } },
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
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::labels::{LabelError, LabelMap, MAX_LABEL_SIDE, read_label_png};
use crate::relight::{Lighting, MaterialParams};

mod paths;
mod save;

pub use paths::{relative_scene_path, resolve_scene_path};
pub use save::label_digest;
use save::save_steps;

/// The format name in `project.json`.
pub const FORMAT: &str = "fvv-project";
/// The newest format version this build writes and reads. Version 2 added
/// [`RelightSettings`]; version-1 files load with those of their grid
/// ([`RelightSettings::for_uv_size`]).
pub const VERSION: u32 = 2;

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

/// Relighting: the detail filter, each material's parameters of Eq. 2 (as
/// estimated, then as the artist overrode them) and the preview's lights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RelightSettings {
    /// Detail filter cutoff: σ of the low-pass in texels of the label grid.
    pub sigma: f32,
    /// k_d, i_s and ρ per material id; a material without an entry has not
    /// been estimated yet.
    pub materials: BTreeMap<u8, MaterialParams>,
    /// The capture light's strengths, as given or estimated.
    pub capture: Option<Lighting>,
    /// The lights the preview (and an export) relights with.
    pub lighting: Lighting,
}

impl RelightSettings {
    /// Nothing estimated yet, the default lights, and the default cutoff
    /// of a `size`² label grid ([`crate::relight::default_sigma`]).
    #[must_use]
    pub fn for_uv_size(size: u32) -> Self {
        Self {
            sigma: crate::relight::default_sigma(size),
            materials: BTreeMap::new(),
            capture: None,
            lighting: Lighting::default(),
        }
    }
}

impl Default for RelightSettings {
    /// [`RelightSettings::for_uv_size`] of 1024.
    fn default() -> Self {
        Self::for_uv_size(1024)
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
    /// Relighting (version 2; absent in version 1).
    #[serde(default)]
    pub relight: RelightSettings,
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
    /// Relighting.
    pub relight: RelightSettings,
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
            // A version-1 file has no relighting: the defaults of its grid.
            relight: if file.version < 2 {
                RelightSettings::for_uv_size(file.uv_size)
            } else {
                file.relight
            },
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
    if f.uv_size == 0 || f.uv_size > MAX_LABEL_SIDE {
        return Err(invalid(
            path,
            format!(
                "uv_size {} is not between 1 and {MAX_LABEL_SIDE}",
                f.uv_size
            ),
        ));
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
    if let Some((name, x)) = relight_numbers(&f.relight)
        .into_iter()
        .find(|(_, x)| !x.is_finite())
    {
        return Err(invalid(path, format!("{name} is {x}, not a finite number")));
    }
    Ok(())
}

/// Every number of the relighting settings, named as in the JSON.
fn relight_numbers(r: &RelightSettings) -> Vec<(String, f32)> {
    let mut out = vec![("relight.sigma".to_string(), r.sigma)];
    for (id, m) in &r.materials {
        let name = |f: &str| format!("relight.materials.{id}.{f}");
        out.extend([
            (name("kd[0]"), m.kd.x),
            (name("kd[1]"), m.kd.y),
            (name("kd[2]"), m.kd.z),
            (name("is"), m.is),
            (name("rho"), m.rho),
        ]);
    }
    let lightings = [
        ("capture", r.capture.as_ref()),
        ("lighting", Some(&r.lighting)),
    ];
    for (what, l) in lightings {
        let Some(l) = l else { continue };
        out.push((format!("relight.{what}.ambient"), l.ambient));
        out.push((format!("relight.{what}.diffuse"), l.diffuse));
        for (j, light) in l.lights.iter().enumerate() {
            let d = light.direction;
            for (k, x) in [d.x, d.y, d.z].into_iter().enumerate() {
                out.push((format!("relight.{what}.lights[{j}].direction[{k}]"), x));
            }
            out.push((
                format!("relight.{what}.lights[{j}].strength"),
                light.strength,
            ));
        }
    }
    out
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

#[cfg(test)]
mod tests;
