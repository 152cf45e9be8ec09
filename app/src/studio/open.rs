//! Opening a project or a scene: the project folder, its data, and the
//! sequence (with the project's layer cache) the rest of the studio reads.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use glam::Vec2;
use image::RgbaImage;

use fvv_core::labels::LabelMap;
use fvv_core::mesh::uv_charts;
use fvv_core::paint::Rect;
use fvv_core::project::{
    self, DamagedFrame, ProjectData, RelightSettings, Settings, Slot, ViewState,
};
use fvv_core::scene::Scene;
use fvv_core::sequence::{Sequence, SequenceParams};

use super::view3d::Pending;
use super::{DEFAULT_UV_SIZE, Document, Open, StudioApp, jobs};

/// The layer cache of a project: top layers the studio built, reused on
/// the next open while the scene's cameras and the builder are the same.
#[must_use]
pub fn layer_cache(project_dir: &Path) -> PathBuf {
    project_dir.join("cache").join("layers")
}

/// What opening a path gives: the project folder, its data, its scene,
/// and the frames whose labels could not be read.
type Opened = (PathBuf, ProjectData, Scene, Vec<DamagedFrame>);

/// Why a path could not be opened.
enum OpenError {
    /// The message says why.
    Failed(String),
    /// The project is fine but its scene is not where it says: the artist
    /// may point it at the scene's new place.
    SceneMoved {
        /// The project folder.
        project: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Resolves what `fvv studio <path>` opens; `scene`, when given, is the
/// scene a project now uses (it moved), recorded in the project.
fn open_project(path: &Path, scene: Option<&Path>) -> Result<Opened, OpenError> {
    if path.join("project.json").exists()
        || (path.join("recovery.json").exists() && !path.join("scene.json").exists())
    {
        let dir = path.to_path_buf();
        let (mut data, damaged) = project::load_salvaging(&dir, Slot::Main)
            .map_err(|e| OpenError::Failed(format!("Could not open the project: {e}")))?;
        let scene_dir = match scene {
            Some(s) => s.to_path_buf(),
            None => project::resolve_scene_path(&dir, &data.scene),
        };
        let opened = Scene::open(&scene_dir).map_err(|e| {
            let message = format!("The project's scene could not be opened: {e}");
            match scene {
                Some(_) => OpenError::Failed(message),
                None => OpenError::SceneMoved {
                    project: dir.clone(),
                    message,
                },
            }
        })?;
        if scene.is_some() {
            data.scene = project::relative_scene_path(&dir, &opened.root);
        }
        check_uv(&data).map_err(OpenError::Failed)?;
        return Ok((dir, data, opened, damaged));
    }
    if scene.is_some() {
        return Err(OpenError::Failed(format!(
            "{} is no project folder: a new scene can only be given to a project",
            path.display()
        )));
    }
    let scene = Scene::open(path)
        .map_err(|e| OpenError::Failed(format!("Could not open the scene: {e}")))?;
    let dir = default_project_dir(&scene.root);
    if dir.join("project.json").exists() {
        return open_project(&dir, None);
    }
    let data = ProjectData {
        relight: RelightSettings::for_uv_size(DEFAULT_UV_SIZE),
        scene: project::relative_scene_path(&dir, &scene.root),
        uv_size: DEFAULT_UV_SIZE,
        materials: Vec::new(),
        labels: Default::default(),
        confidence: Default::default(),
        settings: Settings::default(),
        view: ViewState::default(),
    };
    Ok((dir, data, scene, Vec::new()))
}

fn check_uv(data: &ProjectData) -> Result<(), String> {
    if data.uv_size == 0 || data.uv_size > 8192 {
        return Err(format!(
            "the project's uv_size {} is not usable",
            data.uv_size
        ));
    }
    Ok(())
}

/// The project folder used for a scene opened directly: `<scene>.fvvproj` beside it.
#[must_use]
pub fn default_project_dir(scene_root: &Path) -> PathBuf {
    let name = scene_root
        .file_name()
        .map_or_else(|| "scene".into(), |n| n.to_string_lossy().into_owned());
    scene_root.with_file_name(format!("{name}.fvvproj"))
}

impl StudioApp {
    /// Opens a project folder, or a scene (with its project beside it,
    /// `<scene>.fvvproj`, created on the first save).
    pub fn open_path(&mut self, path: &Path) {
        self.open_with(path, None);
    }

    /// Opens the project at `project` on the scene at `scene` (the scene
    /// moved); the project records the new place when it is saved.
    pub fn open_with_scene(&mut self, project: &Path, scene: &Path) {
        self.open_with(project, Some(scene));
    }

    fn open_with(&mut self, path: &Path, scene: Option<&Path>) {
        self.relocate = None;
        // What was said of the previous path is stale now.
        self.message = None;
        let opened = open_project(path, scene).and_then(|(dir, data, sc, damaged)| {
            let params = SequenceParams {
                cache: Some(layer_cache(&dir)),
                ..SequenceParams::default()
            };
            let seq = Sequence::new(sc, params)
                .map_err(|e| OpenError::Failed(format!("The scene cannot be used: {e}")))?;
            Ok((dir, data, seq, damaged))
        });
        match opened {
            Ok((dir, data, seq, damaged)) => {
                self.recovery = project::recovery_available(&dir);
                self.install(dir, data, Arc::new(seq));
                if let (Some(s), Some(o)) = (scene, &mut self.open) {
                    // The new place is a change of the project, to be saved.
                    o.doc.force_dirty();
                    self.message = Some(format!(
                        "The project now uses the scene in {}; save to keep it.",
                        s.display()
                    ));
                }
                self.mark_damaged(Slot::Main, &damaged);
            }
            Err(OpenError::Failed(e)) => self.message = Some(e),
            Err(OpenError::SceneMoved { project, message }) => {
                self.message = Some(format!(
                    "{message}. If the scene moved, give its new folder."
                ));
                self.relocate = Some((project, String::new()));
            }
        }
    }

    fn install(&mut self, dir: PathBuf, data: ProjectData, seq: Arc<Sequence>) {
        let uv = data.uv_size;
        let frames = seq.frames();
        let frame = data.view.frame.min(frames.saturating_sub(1));
        let job = jobs::layers(seq.clone(), uv, frame, self.wake.clone());
        if let Err(e) = &job {
            self.message = Some(format!("could not start the layer builder: {e}"));
        }
        let mut doc = Document::new(dir, data);
        doc.data.view.frame = frame;
        if doc.data.view.zoom > 0.0 {
            self.canvas.zoom = doc.data.view.zoom;
            self.canvas.pan = Vec2::from_array(doc.data.view.pan);
            self.fit_pending = false;
        } else {
            self.fit_pending = true;
        }
        if doc.data.view.orbit_distance > 0.0 {
            self.orbit.yaw = doc.data.view.orbit_yaw;
            self.orbit.pitch = doc.data.view.orbit_pitch;
            self.orbit.distance = doc.data.view.orbit_distance;
        }
        let charts = uv_charts(&seq.scene().topology.tri_uvs);
        let played = super::played::Played::new(&seq);
        self.open = Some(Open {
            doc,
            seq,
            tops: vec![None; frames],
            charts,
            failed: Vec::new(),
            layers: job.ok(),
            overlay: RgbaImage::new(uv, uv),
            texture: None,
            overlay_frame: None,
            dirty: Rect::empty(),
            positions: None,
            empty_guide: RgbaImage::new(uv, uv),
            empty_labels: LabelMap::new(uv, uv),
            propagation: None,
            truth_note: None,
            preview: None,
            doubt: Default::default(),
            relight: super::relight::Relight::new(self.relit_source()),
            played,
        });
        if let Ok(mut p) = self.pending3d.lock() {
            *p = Pending::default();
        }
    }

    pub(super) fn restore_recovery(&mut self) {
        let Some(o) = &self.open else {
            return;
        };
        let dir = o.doc.project_dir.clone();
        match project::load_salvaging(&dir, Slot::Recovery) {
            Ok((data, damaged)) => {
                let seq = o.seq.clone();
                self.install(dir, data, seq);
                if let Some(o) = &mut self.open {
                    // Restored work is not saved yet: a no-op edit marks it dirty.
                    o.doc.force_dirty();
                }
                self.message = Some("Restored the autosaved work; save to keep it.".into());
                // Intact frames are restored even when some are not.
                self.mark_damaged(Slot::Recovery, &damaged);
            }
            Err(e) => self.message = Some(format!("Could not restore: {e}")),
        }
    }

    /// Records frames whose labels could not be read: each stays empty and
    /// out of propagation's reach until painted, a copy of its file is kept
    /// under `<project>/damaged/`, and the artist is told.
    fn mark_damaged(&mut self, slot: Slot, damaged: &[DamagedFrame]) {
        let Some(o) = &mut self.open else {
            return;
        };
        if damaged.is_empty() {
            return;
        }
        let dir = o.doc.project_dir.clone();
        for d in damaged {
            let kept = project::keep_damaged(&dir, slot, d).map_or_else(
                |_| String::new(),
                |p| format!("; its file is kept as {}", p.display()),
            );
            o.doc.damaged.insert(d.frame, format!("{}{kept}", d.error));
        }
        let frames: Vec<String> = damaged.iter().map(|d| d.frame.to_string()).collect();
        let first = &damaged[0];
        self.message = Some(format!(
            "The labels of frame{} {} could not be read ({}{}); the rest of the project is open. Those frames stay empty, and propagation leaves them alone, until you paint them.",
            if frames.len() == 1 { "" } else { "s" },
            frames.join(", "),
            first.error,
            if damaged.len() > 1 {
                ", and more: see Damaged frames"
            } else {
                ""
            },
        ));
    }
}
