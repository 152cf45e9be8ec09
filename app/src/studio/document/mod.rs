//! The studio's document: materials, per-frame label maps and settings,
//! with an undo stack. Panels never change it directly: they push
//! [`Command`]s, and [`Document::apply`] is the one place that changes
//! state, so undo, redo, dirty tracking and autosave all live here.
//!
//! Keyframes are the frames the artist vouches for: painting a frame makes
//! it one, and propagation never writes over one. Every other labelled
//! frame came from propagation and carries its confidence.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use glam::Vec2;
use image::RgbaImage;

use fvv_core::labels::LabelMap;
use fvv_core::paint::{LabelEdit, Locks, Rect, Stroke};
use fvv_core::project::{MaterialEntry, ProjectData, Settings};
use fvv_core::relight::{Lighting, MaterialParams};

mod frames;
mod history;
mod materials;
mod painting;
mod relight;

use history::Edit;
pub use relight::EstimateResult;

/// Painting tools.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tool {
    /// Paint the selected material.
    Brush,
    /// Clear labels.
    Eraser,
    /// Brush that stops at colour edges of the texture.
    Snap,
    /// Flood fill by colour similarity.
    Fill,
    /// Click points, close to fill the polygon (lasso).
    Polygon,
}

/// Everything that changes the document.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Add a material with a fresh id and select it.
    AddMaterial,
    /// Rename a material.
    Rename(u8, String),
    /// Change a material's colour (consecutive changes of one material merge into one undo step).
    Recolour(u8, [u8; 3]),
    /// Move a material up (-1) or down (+1) in the list.
    Move(u8, i32),
    /// Show or hide a material's overlay.
    SetVisible(u8, bool),
    /// Lock or unlock a material against painting.
    SetLocked(u8, bool),
    /// Delete a material and clear its texels in every frame.
    Delete(u8),
    /// Select the material painted with.
    Select(u8),
    /// Start a brush, eraser or snap stroke at a texel position.
    StrokeBegin(Tool, Vec2),
    /// Continue the stroke.
    StrokeTo(Vec2),
    /// Lift the pen within the stroke: the next point joins nothing before
    /// it (painting in 3D across a UV seam).
    StrokeLift,
    /// End the stroke (one undo step).
    StrokeEnd,
    /// Flood fill from a texel position.
    Fill(Vec2),
    /// Fill a polygon given in texel positions.
    Polygon(Vec<Vec2>),
    /// Undo the last step.
    Undo,
    /// Redo the last undone step.
    Redo,
    /// Show another frame.
    SetFrame(usize),
    /// Change editor settings (not an undo step: preferences of the view).
    Settings(Settings),
    /// Set or clear a labelled frame's keyframe flag.
    SetKeyframe(usize, bool),
    /// Land the results of a propagation run (one undo step).
    ApplyPropagation(Propagation),
    /// Set a material's k_d, i_s and ρ (consecutive changes of one
    /// material merge into one undo step until [`Command::EndGesture`]).
    SetMaterialParams(u8, MaterialParams),
    /// Set the detail filter's cutoff σ in texels (consecutive changes merge).
    SetSigma(f32),
    /// Set the preview's lights (consecutive changes merge).
    SetLighting(Lighting),
    /// A slider or gizmo drag ended: the next change is a new undo step.
    EndGesture,
    /// Land an automatic estimate of the materials (one undo step).
    ApplyEstimate(EstimateResult),
}

/// What a propagation run produced, ready to land in the document.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Propagation {
    /// Labels and confidence of the frames that were not keyframes when
    /// the run started. Frames that are keyframes when the results land
    /// (the artist painted them meanwhile) are skipped.
    pub frames: Vec<PropagatedFrame>,
    /// mIoU against the scene's ground truth, per frame of the run, when
    /// the scene has `labels_uv`.
    pub iou: BTreeMap<usize, f32>,
    /// The frame the run started from, made a keyframe with the results
    /// ("propagate from this frame on").
    pub promote: Option<usize>,
}

/// One frame of a [`Propagation`].
#[derive(Debug, Clone, PartialEq)]
pub struct PropagatedFrame {
    /// The frame.
    pub frame: usize,
    /// Its labels.
    pub labels: LabelMap,
    /// The mIoU propagation expects of the frame, 0..=1
    /// ([`fvv_core::propagate::FrameResult::expected_miou`]): what the
    /// timeline shows and the project keeps as the frame's `confidence`.
    pub confidence: f32,
}

/// What changed, so the views redraw only that.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Changes {
    /// Texels of the current frame that changed.
    pub texels: Rect,
    /// Materials changed (colours, visibility): redraw everything.
    pub all: bool,
    /// The current frame changed.
    pub frame: bool,
    /// Something the artist should be told about the edit.
    pub notice: Option<String>,
}

/// What a run of changes that merge into one undo step edits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Merge {
    /// A material's overlay colour.
    Recolour(u8),
    /// A material's relighting parameters.
    Material(u8),
    /// The detail cutoff.
    Sigma,
    /// The preview's lights.
    Lighting,
}

/// The open document.
pub struct Document {
    /// The project folder (saved there).
    pub project_dir: PathBuf,
    /// Everything a save writes: scene path, UV size, materials, label maps
    /// (with keyframe flags), settings and view.
    pub data: ProjectData,
    /// The material painted with.
    pub selected: Option<u8>,
    /// mIoU of each frame's labels against the scene's ground truth, as
    /// measured by the propagation run that produced them (not saved).
    pub truth_iou: BTreeMap<usize, f32>,
    /// Frames whose saved labels could not be read, and why: they stay
    /// empty, and propagation leaves them alone, until the artist paints
    /// them.
    pub damaged: BTreeMap<usize, String>,
    undo: Vec<Edit>,
    redo: Vec<Edit>,
    stroke: Option<(usize, Stroke, bool)>,
    /// The gesture whose changes the top undo step still absorbs.
    merging: Option<Merge>,
    /// Edits since the last save.
    revision: u64,
    saved_revision: u64,
    autosaved_revision: u64,
}

impl Document {
    /// A document from loaded project data.
    #[must_use]
    pub fn new(project_dir: PathBuf, data: ProjectData) -> Self {
        let selected = data.materials.first().map(|m| m.id);
        Self {
            project_dir,
            data,
            selected,
            truth_iou: BTreeMap::new(),
            damaged: BTreeMap::new(),
            undo: Vec::new(),
            redo: Vec::new(),
            stroke: None,
            merging: None,
            revision: 0,
            saved_revision: 0,
            autosaved_revision: 0,
        }
    }

    /// Unsaved changes exist.
    #[must_use]
    pub fn is_dirty(&self) -> bool {
        self.revision != self.saved_revision
    }

    /// Changes exist that the recovery file does not hold.
    #[must_use]
    pub fn needs_autosave(&self) -> bool {
        self.revision != self.autosaved_revision && self.is_dirty()
    }

    /// Records that revision `rev` is saved (edits made while the save
    /// ran stay unsaved).
    pub fn mark_saved(&mut self, rev: u64) {
        self.saved_revision = rev;
        self.autosaved_revision = self.autosaved_revision.max(rev);
    }

    /// Marks the document as changed without an edit (restored work that
    /// is not saved yet).
    pub fn force_dirty(&mut self) {
        self.revision += 1;
    }

    /// Records that the recovery file holds revision `rev`.
    pub fn mark_autosaved(&mut self, rev: u64) {
        self.autosaved_revision = rev;
    }

    /// The current revision (increases with every change).
    #[must_use]
    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// Undo steps available.
    #[must_use]
    pub fn can_undo(&self) -> bool {
        !self.undo.is_empty()
    }

    /// Redo steps available.
    #[must_use]
    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty()
    }

    /// A stroke is in progress.
    #[must_use]
    pub fn stroking(&self) -> bool {
        self.stroke.is_some()
    }

    /// `frame` has labels and is a keyframe.
    #[must_use]
    pub fn is_keyframe(&self, frame: usize) -> bool {
        self.data.labels.get(&frame).is_some_and(|(_, k)| *k)
    }

    /// The label map of the current frame, if it has one.
    #[must_use]
    pub fn current_labels(&self) -> Option<&LabelMap> {
        self.data
            .labels
            .get(&self.data.view.frame)
            .map(|(m, _)| &**m)
    }

    /// Per-id lock flags.
    #[must_use]
    pub fn locks(&self) -> Locks {
        let mut l = [false; 256];
        for m in &self.data.materials {
            l[m.id as usize] = m.locked;
        }
        l
    }

    /// Per-id colours and visibility of the overlay.
    #[must_use]
    pub fn palette(&self) -> ([[u8; 3]; 256], [bool; 256]) {
        let mut c = [[0u8; 3]; 256];
        let mut v = [false; 256];
        for m in &self.data.materials {
            c[m.id as usize] = m.colour;
            v[m.id as usize] = m.visible;
        }
        (c, v)
    }

    fn material(&self, id: u8) -> Option<&MaterialEntry> {
        self.data.materials.iter().find(|m| m.id == id)
    }

    fn push(&mut self, e: Edit) {
        self.undo.push(e);
        self.redo.clear();
        self.revision += 1;
        self.merging = None;
    }

    /// The current frame's map, created (as a keyframe) if missing:
    /// starting from the nearest earlier labelled frame, so correcting a
    /// later frame starts from what is known.
    fn map_for_edit(&mut self) -> (usize, bool) {
        let f = self.data.view.frame;
        // Painting a damaged frame is the artist's answer to it.
        self.damaged.remove(&f);
        if self.data.labels.contains_key(&f) {
            return (f, false);
        }
        let start = self
            .data
            .labels
            .range(..f)
            .next_back()
            .map(|(_, (m, _))| m.clone())
            .unwrap_or_else(|| Arc::new(LabelMap::new(self.data.uv_size, self.data.uv_size)));
        self.data.labels.insert(f, (start, true));
        (f, true)
    }

    fn material_edit(&mut self, change: impl FnOnce(&mut Vec<MaterialEntry>)) {
        let before = self.data.materials.clone();
        change(&mut self.data.materials);
        if self.data.materials != before {
            let after = self.data.materials.clone();
            self.push(Edit::Materials {
                before,
                after,
                cleared: Vec::new(),
            });
        }
    }

    /// Applies one command. `guide` is the current frame's top layer, when
    /// built. Errors are messages for the artist; the document is unchanged.
    pub fn apply(&mut self, cmd: Command, guide: Option<&RgbaImage>) -> Result<Changes, String> {
        match cmd {
            Command::AddMaterial
            | Command::Rename(..)
            | Command::Recolour(..)
            | Command::Move(..)
            | Command::SetVisible(..)
            | Command::SetLocked(..)
            | Command::Delete(_)
            | Command::Select(_) => self.material_command(cmd),
            Command::StrokeBegin(..)
            | Command::StrokeTo(_)
            | Command::StrokeLift
            | Command::StrokeEnd
            | Command::Fill(_)
            | Command::Polygon(_) => self.paint_command(cmd, guide),
            Command::Undo | Command::Redo => self.history_command(cmd),
            Command::SetFrame(_)
            | Command::Settings(_)
            | Command::SetKeyframe(..)
            | Command::ApplyPropagation(_) => self.frame_command(cmd),
            Command::SetMaterialParams(..)
            | Command::SetSigma(_)
            | Command::SetLighting(_)
            | Command::EndGesture
            | Command::ApplyEstimate(_) => self.relight_command(cmd),
        }
    }

    fn finish_edit(&mut self, f: usize, edit: LabelEdit, created: bool) {
        if edit.is_empty() {
            if created {
                self.data.labels.remove(&f);
            }
        } else {
            let promoted = self.promote(f);
            self.push(Edit::Labels {
                frame: f,
                edit,
                created,
                promoted,
            });
        }
    }

    /// Makes a propagated frame a keyframe once the artist has changed it,
    /// so the next propagation keeps the correction; returns its
    /// confidence before, for undo (None when it was a keyframe already).
    fn promote(&mut self, f: usize) -> Option<Option<f32>> {
        match self.data.labels.get_mut(&f) {
            Some((_, key)) if !*key => {
                *key = true;
                Some(self.data.confidence.remove(&f))
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests;
