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

use fvv_core::labels::{LabelMap, palette_colour};
use fvv_core::paint::{
    BrushMode, BrushParams, LabelEdit, Locks, Rect, Stroke, fill_polygon, flood_fill,
};
use fvv_core::project::{MaterialEntry, ProjectData, Settings};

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
    /// Mean over chart texels of the winning label's probability, 0..=1.
    pub confidence: f32,
}

/// One undo step.
#[derive(Debug, Clone, PartialEq)]
enum Edit {
    Labels {
        frame: usize,
        edit: LabelEdit,
        /// The frame had no label map before this edit.
        created: bool,
        /// The edit made a propagated frame a keyframe; its confidence before.
        promoted: Option<Option<f32>>,
    },
    /// Whole-frame changes: a propagation run, a keyframe flag.
    Frames(Vec<FrameChange>),
    Materials {
        before: Vec<MaterialEntry>,
        after: Vec<MaterialEntry>,
        /// Texels cleared by a delete, per frame.
        cleared: Vec<(usize, LabelEdit)>,
    },
}

/// One frame's state before (`[0]`) and after (`[1]`) an [`Edit::Frames`].
#[derive(Debug, Clone, PartialEq)]
struct FrameChange {
    frame: usize,
    labels: LabelsChange,
    keyframe: [bool; 2],
    confidence: [Option<f32>; 2],
    iou: [Option<f32>; 2],
}

/// How a frame's label map changed.
#[derive(Debug, Clone, PartialEq)]
enum LabelsChange {
    Same,
    /// The frame had no map. The map is held here while the change is
    /// undone and handed back to the document on redo, so the history
    /// never keeps a second copy of it.
    Created(Option<Arc<LabelMap>>),
    /// The texels that differ: index, before, after. Propagation mostly
    /// moves boundaries, so this is usually far smaller than a map.
    Diff(Vec<(u32, u8, u8)>),
    /// The other map (after while undone, before while done), swapped
    /// with the document's: cheaper than a diff when most texels change.
    Swap(Arc<LabelMap>),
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
    undo: Vec<Edit>,
    redo: Vec<Edit>,
    stroke: Option<(usize, Stroke, bool)>,
    /// The material whose recolouring the top undo step still absorbs.
    merging_recolour: Option<u8>,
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
            undo: Vec::new(),
            redo: Vec::new(),
            stroke: None,
            merging_recolour: None,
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
        self.merging_recolour = None;
    }

    /// The current frame's map, created (as a keyframe) if missing:
    /// starting from the nearest earlier labelled frame, so correcting a
    /// later frame starts from what is known.
    fn map_for_edit(&mut self) -> (usize, bool) {
        let f = self.data.view.frame;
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
        let mut ch = Changes::default();
        match cmd {
            Command::AddMaterial => {
                let Some(id) = (1..=255u8).find(|i| self.material(*i).is_none()) else {
                    return Err("all 255 material ids are in use".into());
                };
                let name = format!("material {id}");
                self.material_edit(|m| {
                    m.push(MaterialEntry {
                        id,
                        name,
                        colour: palette_colour(id),
                        visible: true,
                        locked: false,
                    });
                });
                self.selected = Some(id);
            }
            Command::Rename(id, name) => {
                let name = name.trim().to_string();
                if name.is_empty() {
                    return Err("a material needs a name".into());
                }
                self.material_edit(|ms| {
                    if let Some(m) = ms.iter_mut().find(|m| m.id == id) {
                        m.name = name;
                    }
                });
            }
            Command::Recolour(id, colour) => {
                // A colour picker drag sends many changes: they are one step.
                if self.merging_recolour == Some(id)
                    && let Some(Edit::Materials { after, .. }) = self.undo.last_mut()
                {
                    for m in self.data.materials.iter_mut().chain(after.iter_mut()) {
                        if m.id == id {
                            m.colour = colour;
                        }
                    }
                    self.revision += 1;
                } else {
                    self.material_edit(|ms| {
                        if let Some(m) = ms.iter_mut().find(|m| m.id == id) {
                            m.colour = colour;
                        }
                    });
                    self.merging_recolour = Some(id);
                }
                ch.all = true;
            }
            Command::Move(id, dir) => {
                self.material_edit(|ms| {
                    if let Some(i) = ms.iter().position(|m| m.id == id) {
                        let j = (i as i64 + i64::from(dir)).clamp(0, ms.len() as i64 - 1) as usize;
                        ms.swap(i, j);
                    }
                });
            }
            Command::SetVisible(id, v) => {
                self.material_edit(|ms| {
                    if let Some(m) = ms.iter_mut().find(|m| m.id == id) {
                        m.visible = v;
                    }
                });
                ch.all = true;
            }
            Command::SetLocked(id, v) => {
                self.material_edit(|ms| {
                    if let Some(m) = ms.iter_mut().find(|m| m.id == id) {
                        m.locked = v;
                    }
                });
            }
            Command::Delete(id) => {
                if self.material(id).is_some_and(|m| m.locked) {
                    return Err("unlock the material before deleting it".into());
                }
                let before = self.data.materials.clone();
                let name = self
                    .material(id)
                    .map(|m| m.name.clone())
                    .unwrap_or_default();
                self.data.materials.retain(|m| m.id != id);
                let mut cleared = Vec::new();
                let mut freed = 0usize;
                for (&f, (map, _)) in &mut self.data.labels {
                    let Some(first) = map.ids.iter().position(|&v| v == id) else {
                        continue;
                    };
                    let map = Arc::make_mut(map);
                    let snapshot = map.clone();
                    for v in &mut map.ids[first..] {
                        if *v == id {
                            *v = 0;
                            freed += 1;
                        }
                    }
                    cleared.push((f, edit_between(&snapshot, map)));
                }
                if freed > 0 {
                    let frames = cleared.len();
                    ch.notice = Some(format!(
                        "Deleted {name}: {freed} painted texel{} on {frames} frame{} are unlabelled now (Undo restores them)",
                        if freed == 1 { "" } else { "s" },
                        if frames == 1 { "" } else { "s" },
                    ));
                }
                let after = self.data.materials.clone();
                self.push(Edit::Materials {
                    before,
                    after,
                    cleared,
                });
                if self.selected == Some(id) {
                    self.selected = self.data.materials.first().map(|m| m.id);
                }
                ch.all = true;
            }
            Command::Select(id) => {
                if self.material(id).is_some() {
                    self.selected = Some(id);
                }
            }
            Command::StrokeBegin(tool, p) => {
                let (material, mode) = match tool {
                    Tool::Eraser => (0, BrushMode::Erase),
                    Tool::Brush | Tool::Snap => {
                        let Some(id) = self.selected else {
                            return Err("add a material before painting".into());
                        };
                        if self.material(id).is_some_and(|m| m.locked) {
                            return Err("the selected material is locked".into());
                        }
                        let mode = if tool == Tool::Snap {
                            if guide.is_none() {
                                return Err("the edge-snapping brush needs the texture layer, which is still being built".into());
                            }
                            BrushMode::Snap {
                                tolerance: self.data.settings.snap_tolerance,
                            }
                        } else {
                            BrushMode::Paint
                        };
                        (id, mode)
                    }
                    Tool::Fill | Tool::Polygon => return Err("not a brush tool".into()),
                };
                let params = BrushParams {
                    radius: self.data.settings.brush_radius,
                    hardness: self.data.settings.brush_hardness,
                    ..BrushParams::default()
                };
                let locks = self.locks();
                let (f, created) = self.map_for_edit();
                let Some((map, _)) = self.data.labels.get_mut(&f) else {
                    return Err("no label map".into());
                };
                let map = Arc::make_mut(map);
                let mut stroke =
                    Stroke::begin(map, material, params, mode).map_err(|e| e.to_string())?;
                ch.texels = stroke
                    .add_point(map, &locks, guide, p)
                    .map_err(|e| e.to_string())?;
                self.stroke = Some((f, stroke, created));
            }
            Command::StrokeTo(p) => {
                let locks = self.locks();
                if let Some((f, stroke, _)) = &mut self.stroke
                    && let Some((map, _)) = self.data.labels.get_mut(f)
                {
                    ch.texels = stroke
                        .add_point(Arc::make_mut(map), &locks, guide, p)
                        .map_err(|e| e.to_string())?;
                }
            }
            Command::StrokeLift => {
                if let Some((_, stroke, _)) = &mut self.stroke {
                    stroke.lift();
                }
            }
            Command::StrokeEnd => {
                if let Some((f, stroke, created)) = self.stroke.take()
                    && let Some((map, _)) = self.data.labels.get(&f)
                {
                    let edit = stroke.finish(map);
                    self.finish_edit(f, edit, created);
                }
            }
            Command::Fill(p) => {
                let Some(id) = self.selected else {
                    return Err("add a material before filling".into());
                };
                let Some(guide) = guide else {
                    return Err(
                        "flood fill needs the texture layer, which is still being built".into(),
                    );
                };
                if p.x < 0.0
                    || p.y < 0.0
                    || p.x >= self.data.uv_size as f32
                    || p.y >= self.data.uv_size as f32
                {
                    return Ok(ch);
                }
                let locks = self.locks();
                let tolerance = self.data.settings.fill_tolerance;
                let (f, created) = self.map_for_edit();
                let Some((map, _)) = self.data.labels.get_mut(&f) else {
                    return Err("no label map".into());
                };
                let edit = flood_fill(
                    Arc::make_mut(map),
                    guide,
                    (p.x as u32, p.y as u32),
                    tolerance,
                    id,
                    &locks,
                )
                .map_err(|e| e.to_string())?;
                ch.texels = edit.rect;
                self.finish_edit(f, edit, created);
            }
            Command::Polygon(points) => {
                let Some(id) = self.selected else {
                    return Err("add a material before filling".into());
                };
                let locks = self.locks();
                let (f, created) = self.map_for_edit();
                let Some((map, _)) = self.data.labels.get_mut(&f) else {
                    return Err("no label map".into());
                };
                let edit = fill_polygon(Arc::make_mut(map), &points, id, &locks)
                    .map_err(|e| e.to_string())?;
                ch.texels = edit.rect;
                self.finish_edit(f, edit, created);
            }
            Command::Undo => {
                if self.stroke.is_some() {
                    return Ok(ch);
                }
                self.merging_recolour = None;
                if let Some(mut e) = self.undo.pop() {
                    ch = self.revert(&mut e, true);
                    self.redo.push(e);
                    self.revision += 1;
                }
            }
            Command::Redo => {
                if self.stroke.is_some() {
                    return Ok(ch);
                }
                if let Some(mut e) = self.redo.pop() {
                    ch = self.revert(&mut e, false);
                    self.undo.push(e);
                    self.revision += 1;
                }
            }
            Command::SetFrame(f) => {
                if self.stroke.is_none() && f != self.data.view.frame {
                    self.data.view.frame = f;
                    ch.frame = true;
                }
            }
            Command::Settings(s) => {
                if s.overlay_opacity != self.data.settings.overlay_opacity {
                    ch.all = true;
                }
                self.data.settings = s;
            }
            Command::SetKeyframe(f, on) => {
                if self.stroke.is_some() {
                    return Ok(ch);
                }
                ch = self.set_keyframe(f, on)?;
            }
            Command::ApplyPropagation(p) => ch = self.apply_propagation(p)?,
        }
        Ok(ch)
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

    fn set_keyframe(&mut self, f: usize, on: bool) -> Result<Changes, String> {
        let Some((_, key)) = self.data.labels.get(&f) else {
            return Err(format!(
                "frame {f} has no labels yet: paint it, and it becomes a keyframe"
            ));
        };
        if *key == on {
            return Ok(Changes::default());
        }
        let confidence = self.data.confidence.get(&f).copied();
        let iou = self.truth_iou.get(&f).copied();
        let mut e = Edit::Frames(vec![FrameChange {
            frame: f,
            labels: LabelsChange::Same,
            keyframe: [!on, on],
            // A keyframe is the artist's word, not an estimate.
            confidence: [confidence, if on { None } else { confidence }],
            iou: [iou, iou],
        }]);
        let ch = self.revert(&mut e, false);
        self.push(e);
        Ok(ch)
    }

    fn apply_propagation(&mut self, p: Propagation) -> Result<Changes, String> {
        if self.stroke.is_some() {
            return Err("finish the stroke before propagated labels land".into());
        }
        let size = self.data.uv_size;
        if let Some(bad) = p
            .frames
            .iter()
            .find(|r| r.labels.width != size || r.labels.height != size)
        {
            return Err(format!(
                "propagated labels of frame {} are {}x{}, the project's labels are {size}²",
                bad.frame, bad.labels.width, bad.labels.height
            ));
        }
        // A material deleted while the run was going: its texels become
        // unlabelled, as the delete did everywhere else.
        let mut known = [false; 256];
        known[0] = true;
        for m in &self.data.materials {
            known[m.id as usize] = true;
        }
        let mut changes = Vec::new();
        let mut touched = std::collections::BTreeSet::new();
        for r in p.frames {
            let f = r.frame;
            let mut labels = r.labels;
            for v in &mut labels.ids {
                if !known[*v as usize] {
                    *v = 0;
                }
            }
            // NaN and values out of range cannot be saved.
            let c = if r.confidence.is_finite() {
                r.confidence.clamp(0.0, 1.0)
            } else {
                0.0
            };
            let change = match self.data.labels.get(&f) {
                Some((_, true)) => continue,
                Some((old, false)) => {
                    let n = old
                        .ids
                        .iter()
                        .zip(&labels.ids)
                        .filter(|(a, b)| a != b)
                        .count();
                    if n == 0 {
                        LabelsChange::Same
                    } else if n * std::mem::size_of::<(u32, u8, u8)>() < old.ids.len() {
                        LabelsChange::Diff(
                            old.ids
                                .iter()
                                .zip(&labels.ids)
                                .enumerate()
                                .filter(|(_, (a, b))| a != b)
                                .map(|(i, (&a, &b))| (i as u32, a, b))
                                .collect(),
                        )
                    } else {
                        LabelsChange::Swap(Arc::new(labels))
                    }
                }
                None => LabelsChange::Created(Some(Arc::new(labels))),
            };
            touched.insert(f);
            changes.push(FrameChange {
                frame: f,
                labels: change,
                keyframe: [false, false],
                confidence: [self.data.confidence.get(&f).copied(), Some(c)],
                iou: [self.truth_iou.get(&f).copied(), p.iou.get(&f).copied()],
            });
        }
        if let Some(f) = p.promote
            && let Some((_, false)) = self.data.labels.get(&f)
            && !touched.contains(&f)
        {
            touched.insert(f);
            let confidence = self.data.confidence.get(&f).copied();
            let iou = self.truth_iou.get(&f).copied();
            changes.push(FrameChange {
                frame: f,
                labels: LabelsChange::Same,
                keyframe: [false, true],
                confidence: [confidence, None],
                iou: [iou, p.iou.get(&f).copied().or(iou)],
            });
        }
        // Scores of the keyframes the run measured.
        for (&f, &v) in &p.iou {
            if !touched.contains(&f) && self.is_keyframe(f) {
                let before = self.truth_iou.get(&f).copied();
                if before != Some(v) {
                    let confidence = self.data.confidence.get(&f).copied();
                    changes.push(FrameChange {
                        frame: f,
                        labels: LabelsChange::Same,
                        keyframe: [true, true],
                        confidence: [confidence, confidence],
                        iou: [before, Some(v)],
                    });
                }
            }
        }
        if changes.is_empty() {
            return Ok(Changes::default());
        }
        let mut e = Edit::Frames(changes);
        let ch = self.revert(&mut e, false);
        self.push(e);
        Ok(ch)
    }

    /// Undoes (`back`) or redoes an edit; returns what to redraw.
    fn revert(&mut self, e: &mut Edit, back: bool) -> Changes {
        let mut ch = Changes::default();
        match e {
            Edit::Frames(changes) => {
                let side = usize::from(!back);
                for c in changes {
                    let f = c.frame;
                    match &mut c.labels {
                        LabelsChange::Same => {}
                        LabelsChange::Created(held) => {
                            if back {
                                *held = self.data.labels.remove(&f).map(|(m, _)| m);
                            } else if let Some(m) = held.take() {
                                self.data.labels.insert(f, (m, c.keyframe[1]));
                            }
                        }
                        LabelsChange::Swap(other) => {
                            if let Some((m, _)) = self.data.labels.get_mut(&f) {
                                std::mem::swap(m, other);
                            }
                        }
                        LabelsChange::Diff(texels) => {
                            if let Some((m, _)) = self.data.labels.get_mut(&f) {
                                let m = Arc::make_mut(m);
                                for &(i, before, after) in texels.iter() {
                                    if let Some(v) = m.ids.get_mut(i as usize) {
                                        *v = if back { before } else { after };
                                    }
                                }
                            }
                        }
                    }
                    if let Some((_, key)) = self.data.labels.get_mut(&f) {
                        *key = c.keyframe[side];
                    }
                    set_or_remove(&mut self.data.confidence, f, c.confidence[side]);
                    set_or_remove(&mut self.truth_iou, f, c.iou[side]);
                    if f == self.data.view.frame {
                        ch.all = true;
                    }
                }
            }
            Edit::Labels {
                frame,
                edit,
                created,
                promoted,
            } => {
                if let Some(confidence) = promoted {
                    if let Some((_, key)) = self.data.labels.get_mut(frame) {
                        *key = !back;
                    }
                    let c = if back { *confidence } else { None };
                    set_or_remove(&mut self.data.confidence, *frame, c);
                }
                if back && *created {
                    self.data.labels.remove(frame);
                } else {
                    let entry = self.data.labels.entry(*frame).or_insert_with(|| {
                        (
                            Arc::new(LabelMap::new(self.data.uv_size, self.data.uv_size)),
                            true,
                        )
                    });
                    let map = Arc::make_mut(&mut entry.0);
                    if back {
                        edit.undo(map);
                    } else {
                        edit.redo(map);
                    }
                }
                if *frame == self.data.view.frame {
                    ch.all = true;
                }
            }
            Edit::Materials {
                before,
                after,
                cleared,
            } => {
                self.data.materials = if back { before.clone() } else { after.clone() };
                for (f, edit) in cleared {
                    if let Some((map, _)) = self.data.labels.get_mut(f) {
                        let map = Arc::make_mut(map);
                        if back {
                            edit.undo(map);
                        } else {
                            edit.redo(map);
                        }
                    }
                }
                if self.selected.is_some_and(|id| self.material(id).is_none()) {
                    self.selected = self.data.materials.first().map(|m| m.id);
                }
                ch.all = true;
            }
        }
        ch
    }
}

fn set_or_remove(map: &mut BTreeMap<usize, f32>, k: usize, v: Option<f32>) {
    match v {
        Some(v) => {
            map.insert(k, v);
        }
        None => {
            map.remove(&k);
        }
    }
}

/// The edit that turns `before` into `after` (same size), over the tight
/// rectangle of the texels that differ.
fn edit_between(before: &LabelMap, after: &LabelMap) -> LabelEdit {
    let w = before.width as usize;
    let mut rect = Rect::empty();
    for (i, (a, b)) in before.ids.iter().zip(&after.ids).enumerate() {
        if a != b {
            let (x, y) = ((i % w) as u32, (i / w) as u32);
            rect = rect.union(Rect {
                x0: x,
                y0: y,
                x1: x + 1,
                y1: y + 1,
            });
        }
    }
    let grab = |m: &LabelMap| -> Vec<u8> {
        (rect.y0..rect.y1)
            .flat_map(|y| {
                let row = y as usize * w;
                m.ids[row + rect.x0 as usize..row + rect.x1 as usize]
                    .iter()
                    .copied()
            })
            .collect()
    };
    LabelEdit {
        rect,
        before: grab(before),
        after: grab(after),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fvv_core::project::ViewState;
    use std::collections::BTreeMap;

    fn doc() -> Document {
        Document::new(
            PathBuf::from("p"),
            ProjectData {
                scene: "s".into(),
                uv_size: 32,
                materials: Vec::new(),
                labels: BTreeMap::new(),
                confidence: BTreeMap::new(),
                settings: Settings::default(),
                view: ViewState::default(),
            },
        )
    }

    /// A map of the test size with `id` on texels `range`.
    fn filled(id: u8, range: std::ops::Range<usize>) -> LabelMap {
        let mut m = LabelMap::new(32, 32);
        for v in &mut m.ids[range] {
            *v = id;
        }
        m
    }

    /// Material 1, a keyframe at frame 0 and a propagated frame 2.
    fn propagated_doc() -> Document {
        let mut d = doc();
        d.apply(Command::AddMaterial, None).expect("add");
        d.data.labels.insert(0, (Arc::new(filled(1, 0..100)), true));
        d.data
            .labels
            .insert(2, (Arc::new(filled(1, 50..150)), false));
        d.data.confidence.insert(2, 0.5);
        d
    }

    fn run(frames: &[(usize, LabelMap, f32)], promote: Option<usize>) -> Command {
        Command::ApplyPropagation(Propagation {
            frames: frames
                .iter()
                .map(|(f, l, c)| PropagatedFrame {
                    frame: *f,
                    labels: l.clone(),
                    confidence: *c,
                })
                .collect(),
            iou: frames.iter().map(|(f, _, _)| (*f, 0.25)).collect(),
            promote,
        })
    }

    #[test]
    fn propagation_is_one_step_that_never_touches_keyframes() {
        let mut d = propagated_doc();
        let before = d.data.clone();
        let steps_before = d.undo.len();
        let new = filled(1, 10..20);
        d.apply(
            run(
                &[
                    (0, new.clone(), 0.9),
                    (1, new.clone(), 0.8),
                    (2, new.clone(), 0.7),
                ],
                None,
            ),
            None,
        )
        .expect("apply");
        assert_eq!(d.undo.len(), steps_before + 1, "one undo step");
        assert!(
            matches!(
                d.undo.last(),
                Some(Edit::Frames(c)) if matches!(c[1].labels, LabelsChange::Diff(_))
            ),
            "frame 2 changed few texels: held as a diff"
        );
        assert_eq!(d.data.labels[&0], before.labels[&0], "keyframe kept");
        assert_eq!(d.data.labels[&1], (Arc::new(new.clone()), false));
        assert_eq!(d.data.labels[&2], (Arc::new(new.clone()), false));
        assert_eq!(
            d.data.confidence,
            BTreeMap::from([(1, 0.8), (2, 0.7)]),
            "keyframes have no confidence"
        );
        assert_eq!(d.truth_iou.get(&1), Some(&0.25));
        d.apply(Command::Undo, None).expect("undo");
        assert_eq!(d.data, before, "labels, flags and confidences restored");
        assert!(d.truth_iou.is_empty());
        d.apply(Command::Redo, None).expect("redo");
        assert_eq!(d.data.labels[&1], (Arc::new(new.clone()), false));
        assert_eq!(d.data.labels[&2], (Arc::new(new), false));
        assert_eq!(d.data.confidence.get(&2), Some(&0.7));
    }

    #[test]
    fn propagation_replacing_most_texels_undoes_exactly() {
        let mut d = propagated_doc();
        let before = d.data.clone();
        // Nearly every texel of frame 2 changes: held as a whole map.
        let new = filled(1, 300..1024);
        d.apply(run(&[(2, new.clone(), 0.6)], None), None)
            .expect("apply");
        assert!(matches!(
            d.undo.last(),
            Some(Edit::Frames(c)) if matches!(c[0].labels, LabelsChange::Swap(_))
        ));
        assert_eq!(d.data.labels[&2], (Arc::new(new.clone()), false));
        d.apply(Command::Undo, None).expect("undo");
        assert_eq!(d.data, before);
        d.apply(Command::Redo, None).expect("redo");
        assert_eq!(d.data.labels[&2], (Arc::new(new), false));
        d.apply(Command::Undo, None).expect("undo again");
        assert_eq!(d.data, before);
    }

    #[test]
    fn propagation_from_a_frame_promotes_it_and_cleans_unknown_ids() {
        let mut d = propagated_doc();
        let before = d.data.clone();
        // Id 7 is no material (deleted while the run went on); NaN is no confidence.
        let odd = filled(7, 0..10);
        d.apply(run(&[(3, odd, f32::NAN)], Some(2)), None)
            .expect("apply");
        assert_eq!(d.data.labels[&3], (Arc::new(LabelMap::new(32, 32)), false));
        assert_eq!(d.data.confidence.get(&3), Some(&0.0));
        assert!(d.is_keyframe(2), "the start frame became a keyframe");
        assert_eq!(
            d.data.labels[&2].0, before.labels[&2].0,
            "and kept its labels"
        );
        assert_eq!(d.data.confidence.get(&2), None);
        d.apply(Command::Undo, None).expect("undo");
        assert_eq!(d.data, before);
    }

    #[test]
    fn painting_a_propagated_frame_makes_it_a_keyframe() {
        let mut d = propagated_doc();
        d.apply(Command::SetFrame(2), None).expect("frame");
        d.apply(
            Command::StrokeBegin(Tool::Brush, Vec2::new(20.0, 20.0)),
            None,
        )
        .expect("begin");
        d.apply(Command::StrokeEnd, None).expect("end");
        assert!(d.is_keyframe(2));
        assert_eq!(d.data.confidence.get(&2), None);
        d.apply(Command::Undo, None).expect("undo");
        assert!(!d.is_keyframe(2), "undo gives the flag back");
        assert_eq!(d.data.confidence.get(&2), Some(&0.5));
        assert_eq!(*d.data.labels[&2].0, filled(1, 50..150));
        // A stroke that changes nothing leaves the frame as it was.
        d.apply(Command::SetLocked(1, true), None).expect("lock");
        d.apply(
            Command::StrokeBegin(Tool::Eraser, Vec2::new(20.0, 3.0)),
            None,
        )
        .expect("begin");
        d.apply(Command::StrokeEnd, None).expect("end");
        assert!(!d.is_keyframe(2));
    }

    #[test]
    fn keyframe_flag_toggles_as_one_step() {
        let mut d = propagated_doc();
        d.apply(Command::SetKeyframe(0, false), None)
            .expect("clear");
        assert!(!d.is_keyframe(0));
        assert!(d.data.labels.contains_key(&0), "labels stay");
        d.apply(Command::SetKeyframe(2, true), None).expect("set");
        assert!(d.is_keyframe(2));
        assert_eq!(d.data.confidence.get(&2), None);
        d.apply(Command::Undo, None).expect("undo");
        assert_eq!(d.data.confidence.get(&2), Some(&0.5));
        d.apply(Command::Undo, None).expect("undo");
        assert!(d.is_keyframe(0));
        let e = d
            .apply(Command::SetKeyframe(5, true), None)
            .expect_err("no labels");
        assert!(e.contains("frame 5"), "{e}");
    }

    #[test]
    fn stroke_is_one_undo_step_and_restores_bytes() {
        let mut d = doc();
        d.apply(Command::AddMaterial, None).expect("add");
        d.apply(Command::StrokeBegin(Tool::Brush, Vec2::new(5.0, 5.0)), None)
            .expect("begin");
        d.apply(Command::StrokeTo(Vec2::new(20.0, 5.0)), None)
            .expect("to");
        d.apply(Command::StrokeEnd, None).expect("end");
        let painted = d.current_labels().expect("map").clone();
        assert!(painted.ids.iter().filter(|&&v| v == 1).count() > 50);
        d.apply(Command::Undo, None).expect("undo");
        assert!(
            d.current_labels().is_none(),
            "the map the stroke created is gone again"
        );
        d.apply(Command::Redo, None).expect("redo");
        assert_eq!(d.current_labels(), Some(&painted));
        assert!(d.is_dirty());
    }

    #[test]
    fn delete_clears_texels_and_undo_restores_them() {
        let mut d = doc();
        d.apply(Command::AddMaterial, None).expect("add");
        d.apply(
            Command::Polygon(vec![
                Vec2::new(1.0, 1.0),
                Vec2::new(10.0, 1.0),
                Vec2::new(10.0, 10.0),
            ]),
            None,
        )
        .expect("poly");
        let before = d.current_labels().expect("map").clone();
        d.apply(Command::Delete(1), None).expect("delete");
        assert!(d.data.materials.is_empty());
        assert!(d.current_labels().expect("map").ids.iter().all(|&v| v == 0));
        d.apply(Command::Undo, None).expect("undo");
        assert_eq!(d.current_labels(), Some(&before));
        assert_eq!(d.data.materials.len(), 1);
    }

    #[test]
    fn recolour_drags_merge_into_one_step() {
        let mut d = doc();
        d.apply(Command::AddMaterial, None).expect("add");
        let original = d.data.materials[0].colour;
        for c in 0..10u8 {
            d.apply(Command::Recolour(1, [c, 0, 0]), None)
                .expect("recolour");
        }
        assert_eq!(d.data.materials[0].colour, [9, 0, 0]);
        d.apply(Command::Undo, None).expect("undo");
        assert_eq!(d.data.materials[0].colour, original);
    }

    #[test]
    fn locked_material_refuses_painting() {
        let mut d = doc();
        d.apply(Command::AddMaterial, None).expect("add");
        d.apply(Command::SetLocked(1, true), None).expect("lock");
        assert!(
            d.apply(Command::StrokeBegin(Tool::Brush, Vec2::new(5.0, 5.0)), None)
                .is_err()
        );
        assert!(d.apply(Command::Delete(1), None).is_err());
    }
}
