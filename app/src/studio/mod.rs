//! `fvv studio`: the material segmentation editor.
//!
//! The app holds a [`Document`] (materials, label maps, settings) with an
//! undo stack. Panels read the document and push [`Command`]s; `apply_queue`
//! is the one place that applies them each frame, then redraws only what
//! changed. Long jobs (building the top layers, propagating labels,
//! autosave) run on named worker threads. The 3D view uses wgpu when
//! eframe provides it; without it the app still runs, with the UV canvas
//! only.

pub mod document;
pub mod jobs;
pub mod view3d;

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use egui::{
    Color32, Key, KeyboardShortcut, Modifiers, PointerButton, Pos2, Sense, Stroke as UiStroke,
    Vec2 as UiVec2,
};
use glam::{Vec2, Vec3};
use image::RgbaImage;

use fvv_core::flow::Preset;
use fvv_core::labels::LabelMap;
use fvv_core::paint::{Rect, compose_overlay};
use fvv_core::project::{self, ProjectData, Settings, Slot, ViewState};
use fvv_core::raster::pick;
use fvv_core::scene::Scene;

pub use document::{Command, Document, PropagatedFrame, Propagation, Tool};
use jobs::{LayerJob, LayerMsg, PropagateJob, PropagateMsg, PropagateOutcome, PropagateRequest};
use view3d::{MeshCallback, MeshResources, Orbit, Pending, SharedPending};

/// How often unsaved changes are copied to the recovery file.
pub const AUTOSAVE_EVERY: Duration = Duration::from_secs(30);
/// Default label map size for a new project.
pub const DEFAULT_UV_SIZE: u32 = 1024;

/// Where a stroke started, so it continues in the same view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Surface {
    Canvas,
    View3d,
}

/// The UV canvas's view transform: `screen = centre + (texel − pan)·zoom`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanvasView {
    /// Screen points per texel.
    pub zoom: f32,
    /// Texel position shown at the canvas centre.
    pub pan: Vec2,
    /// The canvas rectangle of the last frame.
    pub rect: egui::Rect,
}

impl CanvasView {
    /// Screen position of a texel position.
    #[must_use]
    pub fn to_screen(&self, t: Vec2) -> Pos2 {
        let c = self.rect.center();
        Pos2::new(
            c.x + (t.x - self.pan.x) * self.zoom,
            c.y + (t.y - self.pan.y) * self.zoom,
        )
    }

    /// Texel position under a screen position.
    #[must_use]
    pub fn to_texel(&self, p: Pos2) -> Vec2 {
        let c = self.rect.center();
        Vec2::new(
            (p.x - c.x) / self.zoom + self.pan.x,
            (p.y - c.y) / self.zoom + self.pan.y,
        )
    }

    fn fit(&mut self, size: u32) {
        let s = self.rect.width().min(self.rect.height()).max(1.0);
        self.zoom = 0.95 * s / size.max(1) as f32;
        self.pan = Vec2::splat(size as f32 * 0.5);
    }
}

/// The propagation presets offered, fastest first.
const PRESETS: [(Preset, &str); 3] = [
    (Preset::Fast, "Fast"),
    (Preset::Medium, "Medium"),
    (Preset::Accurate, "Accurate"),
];

/// A propagation run and what it has shown so far.
struct PropagationRun {
    job: PropagateJob,
    /// The keyframes it started from.
    keyframes: Arc<BTreeMap<usize, LabelMap>>,
    /// Made a keyframe when the results land ("from this frame on").
    promote: Option<usize>,
    preset: Preset,
    started: Instant,
    /// The UI frame that first showed its Cancel button.
    cancel_shown_on: Option<u64>,
    /// Confidence and IoU of the frames finished so far.
    live: BTreeMap<usize, (f32, Option<f32>)>,
    /// The artist pressed Cancel: whatever still comes back is dropped.
    cancelled: bool,
    /// Results waiting for a stroke in progress to end.
    ready: Option<Propagation>,
}

/// An open project and everything derived from it.
struct Open {
    doc: Document,
    scene: Arc<Scene>,
    tops: Vec<Option<Arc<RgbaImage>>>,
    job: Option<LayerJob>,
    overlay: RgbaImage,
    texture: Option<egui::TextureHandle>,
    overlay_frame: Option<usize>,
    dirty: Rect,
    positions: Option<(usize, Vec<Vec3>)>,
    empty_guide: RgbaImage,
    empty_labels: LabelMap,
    propagation: Option<PropagationRun>,
    /// The frame the last propagation run finished last, and its preview.
    preview: Option<(usize, egui::TextureHandle)>,
}

/// The studio application.
pub struct StudioApp {
    open: Option<Open>,
    message: Option<String>,
    tool: Tool,
    canvas: CanvasView,
    fit_pending: bool,
    polygon: Vec<Vec2>,
    lasso: bool,
    stroke_on: Option<Surface>,
    paint_in_3d: bool,
    orbit: Orbit,
    wgpu: bool,
    pending3d: SharedPending,
    /// Material being renamed, its edited name, and whether the field got focus yet.
    rename: Option<(u8, String, bool)>,
    recovery: Option<u64>,
    confirm_close: bool,
    autosave_rx: Option<Receiver<Result<u64, String>>>,
    last_autosave: Instant,
    queue: Vec<Command>,
    /// Propagation speed against accuracy.
    preset: Preset,
}

impl StudioApp {
    /// Creates the app and opens `path` (a project folder or a scene) if given.
    pub fn new(cc: &eframe::CreationContext<'_>, path: Option<&Path>) -> Self {
        let wgpu = if let Some(rs) = &cc.wgpu_render_state {
            let res = MeshResources::new(&rs.device, rs.target_format);
            rs.renderer.write().callback_resources.insert(res);
            true
        } else {
            false
        };
        let mut app = Self {
            open: None,
            message: None,
            tool: Tool::Brush,
            canvas: CanvasView {
                zoom: 1.0,
                pan: Vec2::ZERO,
                rect: egui::Rect::from_min_size(Pos2::ZERO, UiVec2::splat(512.0)),
            },
            fit_pending: true,
            polygon: Vec::new(),
            lasso: false,
            stroke_on: None,
            paint_in_3d: false,
            orbit: Orbit {
                yaw: 0.5,
                pitch: 0.15,
                distance: 3.2,
                target: Vec3::new(0.0, 0.95, 0.0),
            },
            wgpu,
            pending3d: SharedPending::default(),
            rename: None,
            recovery: None,
            confirm_close: false,
            autosave_rx: None,
            last_autosave: Instant::now(),
            queue: Vec::new(),
            preset: Preset::Medium,
        };
        if let Some(p) = path {
            app.open_path(p);
        }
        app
    }

    /// The open document, if any.
    #[must_use]
    pub fn document(&self) -> Option<&Document> {
        self.open.as_ref().map(|o| &o.doc)
    }

    /// The message shown to the artist (errors, save confirmations).
    #[must_use]
    pub fn message(&self) -> Option<&str> {
        self.message.as_deref()
    }

    /// The current frame's top layer has been built.
    #[must_use]
    pub fn layers_ready(&self) -> bool {
        self.open.as_ref().is_some_and(|o| {
            o.tops
                .get(o.doc.data.view.frame)
                .is_some_and(Option::is_some)
        })
    }

    /// A propagation run is going, or its results have not landed yet.
    #[must_use]
    pub fn propagating(&self) -> bool {
        self.open.as_ref().is_some_and(|o| o.propagation.is_some())
    }

    /// The UV canvas transform of the last frame.
    #[must_use]
    pub fn canvas(&self) -> CanvasView {
        self.canvas
    }

    /// Opens a project folder, or a scene (with its project beside it,
    /// `<scene>.fvvproj`, created on the first save).
    pub fn open_path(&mut self, path: &Path) {
        match open_project(path) {
            Ok((dir, data, scene)) => {
                self.recovery = project::recovery_available(&dir);
                self.install(dir, data, scene);
            }
            Err(e) => self.message = Some(e),
        }
    }

    fn install(&mut self, dir: PathBuf, data: ProjectData, scene: Arc<Scene>) {
        let uv = data.uv_size;
        let frames = scene.frames();
        let frame = data.view.frame.min(frames.saturating_sub(1));
        let job = LayerJob::start(scene.clone(), uv, layer_cache(&dir), frame);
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
        self.open = Some(Open {
            doc,
            scene,
            tops: vec![None; frames],
            job: job.ok(),
            overlay: RgbaImage::new(uv, uv),
            texture: None,
            overlay_frame: None,
            dirty: Rect::empty(),
            positions: None,
            empty_guide: RgbaImage::new(uv, uv),
            empty_labels: LabelMap::new(uv, uv),
            propagation: None,
            preview: None,
        });
        if let Ok(mut p) = self.pending3d.lock() {
            *p = Pending::default();
        }
    }

    /// Queues a command, applied at the start of the next frame (tests and panels use this).
    pub fn push(&mut self, cmd: Command) {
        self.queue.push(cmd);
    }

    fn apply_queue(&mut self) {
        let Some(o) = &mut self.open else {
            self.queue.clear();
            return;
        };
        for cmd in std::mem::take(&mut self.queue) {
            let frame = o.doc.data.view.frame;
            let guide = o.tops.get(frame).and_then(Option::as_ref).cloned();
            match o.doc.apply(cmd, guide.as_deref()) {
                Ok(ch) => {
                    if ch.all || ch.frame {
                        o.overlay_frame = None;
                    }
                    o.dirty = o.dirty.union(ch.texels);
                }
                Err(e) => self.message = Some(e),
            }
        }
    }

    fn save(&mut self) {
        let Some(o) = &mut self.open else {
            return;
        };
        o.doc.data.view.zoom = self.canvas.zoom;
        o.doc.data.view.pan = self.canvas.pan.to_array();
        o.doc.data.view.orbit_yaw = self.orbit.yaw;
        o.doc.data.view.orbit_pitch = self.orbit.pitch;
        o.doc.data.view.orbit_distance = self.orbit.distance;
        match project::save(&o.doc.project_dir, &o.doc.data, Slot::Main) {
            Ok(()) => {
                o.doc.mark_saved();
                self.message = Some(format!("Saved {}", o.doc.project_dir.display()));
            }
            Err(e) => self.message = Some(format!("Save failed, nothing was overwritten: {e}")),
        }
    }

    fn poll_jobs(&mut self, ctx: &egui::Context) {
        let Some(o) = &mut self.open else {
            return;
        };
        if let Some(job) = &o.job {
            let mut finished = false;
            for msg in job.poll() {
                match msg {
                    LayerMsg::Frame(f, img) => {
                        if f == o.doc.data.view.frame {
                            o.overlay_frame = None;
                        }
                        if let Some(slot) = o.tops.get_mut(f) {
                            *slot = Some(img);
                        }
                    }
                    LayerMsg::Failed(e) => {
                        self.message = Some(format!("Building layers failed: {e}"))
                    }
                    LayerMsg::Finished => finished = true,
                }
            }
            if finished {
                o.job = None;
            } else {
                ctx.request_repaint_after(Duration::from_millis(100));
            }
        }
        if let Some(rx) = &self.autosave_rx
            && let Ok(r) = rx.try_recv()
        {
            match r {
                Ok(rev) => o.doc.mark_autosaved(rev),
                Err(e) => self.message = Some(format!("Autosave failed: {e}")),
            }
            self.autosave_rx = None;
        }
        if self.autosave_rx.is_none()
            && o.doc.needs_autosave()
            && self.last_autosave.elapsed() >= AUTOSAVE_EVERY
            && !o.doc.stroking()
        {
            self.last_autosave = Instant::now();
            match jobs::autosave(
                o.doc.project_dir.clone(),
                o.doc.data.clone(),
                o.doc.revision(),
            ) {
                Ok(rx) => self.autosave_rx = Some(rx),
                Err(e) => self.message = Some(format!("Autosave failed: {e}")),
            }
        }
        if o.doc.is_dirty() {
            ctx.request_repaint_after(AUTOSAVE_EVERY);
        }
    }

    /// Recomposes what changed of the overlay and hands it to both views.
    fn refresh_overlay(&mut self, ctx: &egui::Context) {
        let Some(o) = &mut self.open else {
            return;
        };
        let frame = o.doc.data.view.frame;
        let guide = o
            .tops
            .get(frame)
            .and_then(Option::as_ref)
            .map_or(&o.empty_guide, |g| g.as_ref());
        let labels = o.doc.current_labels().unwrap_or(&o.empty_labels);
        let (colours, visible) = o.doc.palette();
        let opacity = o.doc.data.settings.overlay_opacity;
        let size = o.overlay.width();
        let full = Rect::full(size, size);
        let whole = o.overlay_frame != Some(frame) || o.texture.is_none();
        let r = if whole {
            full
        } else {
            clamp_rect(o.dirty, size)
        };
        o.dirty = Rect::empty();
        if !r.is_empty() {
            if let Err(e) = compose_overlay(
                &mut o.overlay,
                guide,
                labels,
                &colours,
                &visible,
                opacity,
                r,
            ) {
                self.message = Some(e.to_string());
                return;
            }
            if whole {
                let img = egui::ColorImage::from_rgba_unmultiplied(
                    [size as usize, size as usize],
                    o.overlay.as_raw(),
                );
                match &mut o.texture {
                    Some(t) => t.set(img, egui::TextureOptions::NEAREST),
                    None => {
                        o.texture =
                            Some(ctx.load_texture("uv-overlay", img, egui::TextureOptions::NEAREST))
                    }
                }
                if let Ok(mut p) = self.pending3d.lock() {
                    p.overlay = Some(Arc::new(o.overlay.clone()));
                }
                o.overlay_frame = Some(frame);
            } else {
                let raw = o.overlay.as_raw();
                let mut bytes = Vec::with_capacity(r.area() * 4);
                for y in r.y0..r.y1 {
                    let start = ((y * size + r.x0) * 4) as usize;
                    bytes.extend_from_slice(&raw[start..start + (r.width() * 4) as usize]);
                }
                if let Some(t) = &mut o.texture {
                    let img = egui::ColorImage::from_rgba_unmultiplied(
                        [r.width() as usize, r.height() as usize],
                        &bytes,
                    );
                    t.set_partial(
                        [r.x0 as usize, r.y0 as usize],
                        img,
                        egui::TextureOptions::NEAREST,
                    );
                }
                if let Ok(mut p) = self.pending3d.lock() {
                    p.patches.push((r, bytes));
                }
            }
        }
        // Geometry for the 3D view follows the frame.
        if o.positions.as_ref().is_none_or(|(f, _)| *f != frame) {
            match o.scene.load_positions(frame) {
                Ok(pos) => {
                    let v = view3d::vertices(&o.scene.topology, &pos);
                    if let Ok(mut p) = self.pending3d.lock() {
                        p.vertices = Some(Arc::new(v));
                    }
                    o.positions = Some((frame, pos));
                }
                Err(e) => {
                    self.message = Some(e.to_string());
                    o.positions = Some((frame, Vec::new()));
                }
            }
        }
    }

    fn shortcuts(&mut self, ui: &mut egui::Ui) {
        let (undo, redo, redo_y, save, grow, shrink, esc, enter) = ui.input_mut(|i| {
            // Ctrl+Shift+Z before Ctrl+Z: the plain shortcut would also match it.
            let redo = i.consume_shortcut(&KeyboardShortcut::new(
                Modifiers::COMMAND | Modifiers::SHIFT,
                Key::Z,
            ));
            (
                i.consume_shortcut(&KeyboardShortcut::new(Modifiers::COMMAND, Key::Z)),
                redo,
                i.consume_shortcut(&KeyboardShortcut::new(Modifiers::COMMAND, Key::Y)),
                i.consume_shortcut(&KeyboardShortcut::new(Modifiers::COMMAND, Key::S)),
                i.key_pressed(Key::CloseBracket),
                i.key_pressed(Key::OpenBracket),
                i.key_pressed(Key::Escape),
                i.key_pressed(Key::Enter),
            )
        });
        if ui.ctx().egui_wants_keyboard_input() && !(undo || redo || redo_y || save) {
            return;
        }
        if undo {
            self.push(Command::Undo);
        }
        if redo || redo_y {
            self.push(Command::Redo);
        }
        if save {
            self.save();
        }
        if let Some(o) = &self.open
            && (grow || shrink)
        {
            let mut s = o.doc.data.settings.clone();
            s.brush_radius = if grow {
                s.brush_radius * 1.25
            } else {
                s.brush_radius / 1.25
            }
            .clamp(0.5, 512.0);
            self.push(Command::Settings(s));
        }
        if esc {
            self.polygon.clear();
        }
        if enter && self.polygon.len() >= 3 {
            let points = std::mem::take(&mut self.polygon);
            self.push(Command::Polygon(points));
        }
    }

    fn top_bar(&mut self, ui: &mut egui::Ui) {
        ui.horizontal_wrapped(|ui| {
            let has_doc = self.open.is_some();
            if ui
                .add_enabled(has_doc, egui::Button::new("Save"))
                .on_hover_text("Ctrl+S")
                .clicked()
            {
                self.save();
            }
            let (can_undo, can_redo) = self
                .open
                .as_ref()
                .map_or((false, false), |o| (o.doc.can_undo(), o.doc.can_redo()));
            if ui
                .add_enabled(can_undo, egui::Button::new("Undo"))
                .on_hover_text("Ctrl+Z")
                .clicked()
            {
                self.push(Command::Undo);
            }
            if ui
                .add_enabled(can_redo, egui::Button::new("Redo"))
                .on_hover_text("Ctrl+Shift+Z")
                .clicked()
            {
                self.push(Command::Redo);
            }
            ui.separator();
            for (tool, name) in [
                (Tool::Brush, "Brush"),
                (Tool::Eraser, "Eraser"),
                (Tool::Snap, "Snap brush"),
                (Tool::Fill, "Fill"),
                (Tool::Polygon, "Polygon"),
            ] {
                if ui.selectable_label(self.tool == tool, name).clicked() {
                    self.tool = tool;
                    self.polygon.clear();
                }
            }
            ui.separator();
            if ui.button("Fit").clicked() {
                self.fit_pending = true;
            }
            ui.checkbox(&mut self.paint_in_3d, "Paint in 3D");
        });
        ui.horizontal_wrapped(|ui| {
            ui.spacing_mut().slider_width = 110.0;
            if let Some(o) = &self.open {
                let mut s: Settings = o.doc.data.settings.clone();
                let before = s.clone();
                ui.add(
                    egui::Slider::new(&mut s.brush_radius, 0.5..=256.0)
                        .logarithmic(true)
                        .text("Radius"),
                );
                ui.add(egui::Slider::new(&mut s.brush_hardness, 0.0..=1.0).text("Hardness"));
                ui.add(egui::Slider::new(&mut s.fill_tolerance, 0.0..=1.0).text("Fill tolerance"));
                ui.add(egui::Slider::new(&mut s.snap_tolerance, 0.0..=1.0).text("Snap tolerance"));
                ui.add(egui::Slider::new(&mut s.overlay_opacity, 0.0..=1.0).text("Opacity"));
                if s != before {
                    self.push(Command::Settings(s));
                }
            }
        });
    }

    fn status_bar(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            if let Some(o) = &self.open {
                if let Some(job) = &o.job {
                    let done = job.done.load(std::sync::atomic::Ordering::Relaxed);
                    ui.label("Building layers");
                    ui.add(
                        egui::ProgressBar::new(done as f32 / job.total.max(1) as f32)
                            .desired_width(160.0)
                            .text(format!("{done}/{}", job.total)),
                    );
                    if ui.button("Cancel").clicked() {
                        job.cancel();
                    }
                }
                let dirty = if o.doc.is_dirty() {
                    " (unsaved changes)"
                } else {
                    ""
                };
                ui.label(format!("{}{dirty}", o.doc.project_dir.display()));
            }
            if let Some(m) = self.message.clone() {
                ui.separator();
                ui.label(m);
                if ui.small_button("Dismiss").clicked() {
                    self.message = None;
                }
            }
        });
    }

    fn materials_panel(&mut self, ui: &mut egui::Ui) {
        ui.heading("Materials");
        if ui.button("Add material").clicked() {
            self.push(Command::AddMaterial);
        }
        let Some(o) = &self.open else {
            return;
        };
        let mats = o.doc.data.materials.clone();
        let selected = o.doc.selected;
        let mut cmds = Vec::new();
        egui::ScrollArea::vertical().show(ui, |ui| {
            for m in &mats {
                ui.separator();
                ui.horizontal(|ui| {
                    let mut c = m.colour;
                    if ui.color_edit_button_srgb(&mut c).changed() {
                        cmds.push(Command::Recolour(m.id, c));
                    }
                    match &mut self.rename {
                        Some((id, text, focused)) if *id == m.id => {
                            let r = ui.add(egui::TextEdit::singleline(text).desired_width(100.0));
                            if !*focused {
                                r.request_focus();
                                *focused = true;
                            }
                            if r.lost_focus() {
                                cmds.push(Command::Rename(m.id, text.clone()));
                                self.rename = None;
                            }
                        }
                        _ => {
                            let r = ui.selectable_label(selected == Some(m.id), &m.name);
                            if r.clicked() {
                                cmds.push(Command::Select(m.id));
                            }
                            if r.double_clicked() {
                                start_rename(&mut self.rename, &mut cmds, m.id, &m.name);
                            }
                        }
                    }
                });
                ui.horizontal(|ui| {
                    let mut v = m.visible;
                    if ui.checkbox(&mut v, "Visible").changed() {
                        cmds.push(Command::SetVisible(m.id, v));
                    }
                    let mut l = m.locked;
                    if ui.checkbox(&mut l, "Locked").changed() {
                        cmds.push(Command::SetLocked(m.id, l));
                    }
                });
                ui.horizontal(|ui| {
                    if ui.small_button("Up").clicked() {
                        cmds.push(Command::Move(m.id, -1));
                    }
                    if ui.small_button("Down").clicked() {
                        cmds.push(Command::Move(m.id, 1));
                    }
                    if ui.small_button("Rename").clicked() {
                        start_rename(&mut self.rename, &mut cmds, m.id, &m.name);
                    }
                    if ui.small_button("Delete").clicked() {
                        cmds.push(Command::Delete(m.id));
                    }
                });
            }
        });
        self.queue.extend(cmds);
    }

    fn timeline(&mut self, ui: &mut egui::Ui) {
        let Some(o) = &self.open else {
            return;
        };
        let frames = o.scene.frames();
        let cur = o.doc.data.view.frame;
        let now = ui.ctx().cumulative_frame_nr();
        let running = o.propagation.is_some();
        let mut cmds = Vec::new();
        let mut start = None;
        let mut cancel = false;
        let mut cancel_shown = false;
        // Fixed rows, so nothing moves under the pointer as frames change.
        ui.horizontal(|ui| {
            ui.label("Frame");
            let mut f = cur;
            let r = ui.add(
                egui::Slider::new(&mut f, 0..=frames.saturating_sub(1)).text("of the sequence"),
            );
            if r.changed() {
                cmds.push(Command::SetFrame(f));
            }
            let least = o
                .doc
                .data
                .confidence
                .iter()
                .min_by(|a, b| a.1.total_cmp(b.1))
                .map(|(&f, _)| f);
            if ui
                .add_enabled(least.is_some(), egui::Button::new("Least confident frame"))
                .on_hover_text("Jump to the propagated frame that most needs a look")
                .clicked()
                && let Some(f) = least
            {
                cmds.push(Command::SetFrame(f));
            }
            ui.separator();
            match o.doc.data.labels.get(&cur) {
                Some((_, true)) => {
                    ui.label("Keyframe");
                    if ui
                        .button("Clear keyframe")
                        .on_hover_text("The next propagation may then replace this frame's labels")
                        .clicked()
                    {
                        cmds.push(Command::SetKeyframe(cur, false));
                    }
                }
                Some((_, false)) => {
                    match o.doc.data.confidence.get(&cur) {
                        Some(c) => ui.label(format!("Propagated, confidence {c:.3}")),
                        None => ui.label("Not a keyframe"),
                    };
                    if ui
                        .button("Make keyframe")
                        .on_hover_text("Keep these labels: propagation never changes a keyframe (painting a frame makes it one too)")
                        .clicked()
                    {
                        cmds.push(Command::SetKeyframe(cur, true));
                    }
                }
                None => {
                    ui.weak("No labels on this frame");
                }
            }
        });
        ui.horizontal(|ui| {
            ui.add_enabled_ui(!running, |ui| {
                egui::ComboBox::from_label("Preset")
                    .selected_text(preset_name(self.preset))
                    .show_ui(ui, |ui| {
                        for (p, name) in PRESETS {
                            ui.selectable_value(&mut self.preset, p, name);
                        }
                    })
                    .response
                    .on_hover_text("Fast is for a first look; Accurate follows boundaries best");
            });
            if ui
                .add_enabled(!running, egui::Button::new("Propagate all frames"))
                .on_hover_text(
                    "Carry the keyframes' labels to every other frame; keyframes are never changed",
                )
                .clicked()
            {
                start = Some(None);
            }
            if ui
                .add_enabled(!running, egui::Button::new("Propagate from this frame on"))
                .on_hover_text("Make this frame a keyframe and redo the frames after it")
                .clicked()
            {
                start = Some(Some(cur));
            }
            if let Some(run) = &o.propagation {
                let done = run.job.done.load(std::sync::atomic::Ordering::Relaxed);
                ui.add(
                    egui::ProgressBar::new(done as f32 / run.job.total.max(1) as f32)
                        .desired_width(160.0)
                        .text(format!("Propagating {done}/{}", run.job.total)),
                );
                if run.cancelled {
                    ui.add_enabled(false, egui::Button::new("Cancelling…"));
                } else {
                    cancel_shown = run.cancel_shown_on.is_none();
                    if ui
                        .button("Cancel propagation")
                        .on_hover_text("Stop; the document stays as it is")
                        .clicked()
                    {
                        cancel = true;
                    }
                }
            }
        });
        ui.horizontal(|ui| {
            let w = ui.available_width() - PREVIEW_SIDE - ui.spacing().item_spacing.x;
            if let Some(f) = timeline_strip(ui, o, w.max(100.0)) {
                cmds.push(Command::SetFrame(f));
            }
            let (rect, resp) = ui.allocate_exact_size(UiVec2::splat(PREVIEW_SIDE), Sense::click());
            if let Some((f, tex)) = &o.preview {
                let painter = ui.painter_at(rect);
                painter.rect_filled(rect, 2.0, Color32::from_gray(30));
                let size = tex.size_vec2();
                let s = (rect.width() / size.x).min(rect.height() / size.y);
                let img = egui::Rect::from_center_size(rect.center(), size * s);
                painter.image(
                    tex.id(),
                    img,
                    egui::Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0)),
                    Color32::WHITE,
                );
                painter.text(
                    rect.left_bottom() + UiVec2::new(3.0, -2.0),
                    egui::Align2::LEFT_BOTTOM,
                    format!("{f}"),
                    egui::FontId::proportional(10.0),
                    Color32::WHITE,
                );
                if resp
                    .on_hover_text(format!(
                        "Frame {f} as propagation left it; click to go there"
                    ))
                    .clicked()
                {
                    cmds.push(Command::SetFrame(*f));
                }
            }
        });
        self.queue.extend(cmds);
        if let Some(run) = self.open.as_mut().and_then(|o| o.propagation.as_mut()) {
            if cancel_shown {
                run.cancel_shown_on = Some(now);
            }
            if cancel {
                run.cancelled = true;
                run.job.cancel();
            }
        }
        if let Some(from) = start {
            self.start_propagation(from, ui.ctx());
        }
    }

    /// Starts a propagation run over every frame (`from` None) or from
    /// `from` on, which then becomes a keyframe. Explains instead when
    /// there is nothing to propagate.
    fn start_propagation(&mut self, from: Option<usize>, ctx: &egui::Context) {
        let Some(o) = &mut self.open else {
            return;
        };
        if o.propagation.is_some() {
            return;
        }
        let frames = o.scene.frames();
        let mut keyframes: BTreeMap<usize, LabelMap> = o
            .doc
            .data
            .labels
            .iter()
            .filter(|(_, (_, key))| *key)
            .map(|(&f, (m, _))| (f, m.clone()))
            .collect();
        let (range, promote): (Range<usize>, Option<usize>) = match from {
            None => (0..frames, None),
            Some(f) => {
                let Some((m, key)) = o.doc.data.labels.get(&f) else {
                    self.message = Some(format!(
                        "Frame {f} has no labels to propagate from: paint it first (it becomes a keyframe), or use Propagate all frames."
                    ));
                    return;
                };
                keyframes.insert(f, m.clone());
                (f..frames, (!key).then_some(f))
            }
        };
        if keyframes.is_empty() {
            self.message = Some(
                "No keyframe yet: paint the materials on one frame (a painted frame becomes a keyframe), then propagate them to the others."
                    .into(),
            );
            return;
        }
        if keyframes.values().all(|m| m.ids.iter().all(|&v| v == 0)) {
            self.message = Some(
                "The keyframes have no painted texels yet: paint some materials first.".into(),
            );
            return;
        }
        if range.clone().all(|f| keyframes.contains_key(&f)) {
            self.message = Some(
                "Every frame in range is a keyframe, so there is nothing to propagate. Clear a frame's keyframe flag to let propagation redo it."
                    .into(),
            );
            return;
        }
        let keyframes = Arc::new(keyframes);
        let req = PropagateRequest {
            scene: o.scene.clone(),
            uv_size: o.doc.data.uv_size,
            range,
            keyframes: keyframes.clone(),
            preset: self.preset,
            tops: o.tops.clone(),
            cache_dir: layer_cache(&o.doc.project_dir),
            palette: o.doc.palette(),
            opacity: o.doc.data.settings.overlay_opacity,
        };
        match PropagateJob::start(req) {
            Ok(job) => {
                o.propagation = Some(PropagationRun {
                    job,
                    keyframes,
                    promote,
                    preset: self.preset,
                    started: Instant::now(),
                    cancel_shown_on: None,
                    live: BTreeMap::new(),
                    cancelled: false,
                    ready: None,
                });
                ctx.request_repaint();
            }
            Err(e) => self.message = Some(format!("Could not start propagation: {e}")),
        }
    }

    /// Takes what the propagation job reported. Runs after the panels, so
    /// a Cancel clicked this frame wins over results that arrived
    /// meanwhile; and not before the frame after the one that first showed
    /// Cancel, so the artist can always stop a run before it lands.
    fn poll_propagation(&mut self, ctx: &egui::Context) {
        let Some(o) = &mut self.open else {
            return;
        };
        let Some(run) = &mut o.propagation else {
            return;
        };
        if run
            .cancel_shown_on
            .is_none_or(|f| f >= ctx.cumulative_frame_nr())
            && !run.cancelled
        {
            ctx.request_repaint();
            return;
        }
        let mut finished = false;
        for msg in run.job.poll() {
            match msg {
                PropagateMsg::Frame(m) => {
                    run.live.insert(m.frame, (m.confidence, m.iou));
                    let size = [m.preview.width() as usize, m.preview.height() as usize];
                    let img = egui::ColorImage::from_rgba_unmultiplied(size, m.preview.as_raw());
                    match &mut o.preview {
                        Some((f, t)) => {
                            *f = m.frame;
                            t.set(img, egui::TextureOptions::LINEAR);
                        }
                        None => {
                            let t = ctx.load_texture(
                                "propagation-preview",
                                img,
                                egui::TextureOptions::LINEAR,
                            );
                            o.preview = Some((m.frame, t));
                        }
                    }
                }
                PropagateMsg::Finished(outcome) => {
                    finished = true;
                    match outcome {
                        _ if run.cancelled => {
                            self.message =
                                Some("Propagation cancelled; the document is unchanged.".into());
                        }
                        PropagateOutcome::Cancelled => {
                            self.message =
                                Some("Propagation cancelled; the document is unchanged.".into());
                        }
                        PropagateOutcome::Failed(e) => {
                            self.message =
                                Some(format!("Propagation failed, nothing was changed: {e}"));
                        }
                        PropagateOutcome::Done(results) => {
                            let start = run.job.range.start;
                            run.ready = Some(Propagation {
                                frames: results
                                    .into_iter()
                                    .enumerate()
                                    .map(|(i, r)| (start + i, r))
                                    .filter(|(f, _)| !run.keyframes.contains_key(f))
                                    .map(|(frame, r)| PropagatedFrame {
                                        frame,
                                        labels: r.labels,
                                        confidence: r.confidence,
                                    })
                                    .collect(),
                                iou: run
                                    .live
                                    .iter()
                                    .filter_map(|(&f, &(_, iou))| Some((f, iou?)))
                                    .collect(),
                                promote: run.promote,
                            });
                        }
                    }
                }
            }
        }
        if let Some(p) = run.ready.take() {
            if o.doc.stroking() {
                // Land after the stroke: it holds undo records of its frame.
                run.ready = Some(p);
                ctx.request_repaint_after(Duration::from_millis(50));
                return;
            }
            self.message = Some(landing_summary(&o.doc, run, &p));
            self.queue.push(Command::ApplyPropagation(p));
            o.propagation = None;
        } else if finished {
            o.propagation = None;
        } else {
            ctx.request_repaint_after(Duration::from_millis(50));
        }
    }

    fn uv_canvas(&mut self, ui: &mut egui::Ui, rect: egui::Rect) {
        let resp = ui.interact(rect, egui::Id::unique("uv-canvas"), Sense::click_and_drag());
        self.canvas.rect = rect;
        let Some(o) = &self.open else {
            ui.painter().text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                "Open a scene or project",
                egui::FontId::proportional(16.0),
                Color32::GRAY,
            );
            return;
        };
        let size = o.doc.data.uv_size;
        if self.fit_pending {
            self.canvas.fit(size);
            self.fit_pending = false;
        }
        // Navigation: wheel zooms about the cursor, middle or space drag pans.
        let (scroll, hover, space) = ui.input(|i| {
            (
                i.smooth_scroll_delta.y,
                i.pointer.hover_pos(),
                i.key_down(Key::Space),
            )
        });
        if resp.hovered()
            && scroll != 0.0
            && let Some(h) = hover
        {
            let t = self.canvas.to_texel(h);
            self.canvas.zoom = (self.canvas.zoom * (scroll * 0.002).exp()).clamp(0.02, 64.0);
            let c = rect.center();
            self.canvas.pan = t - Vec2::new(h.x - c.x, h.y - c.y) / self.canvas.zoom;
        }
        if resp.dragged_by(PointerButton::Middle)
            || (space && resp.dragged_by(PointerButton::Primary))
        {
            let d = resp.drag_delta();
            self.canvas.pan -= Vec2::new(d.x, d.y) / self.canvas.zoom;
        }
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 0.0, Color32::from_gray(28));
        let r = egui::Rect::from_min_max(
            self.canvas.to_screen(Vec2::ZERO),
            self.canvas.to_screen(Vec2::splat(size as f32)),
        );
        painter.rect_filled(r, 0.0, Color32::from_gray(60));
        if let Some(t) = &o.texture {
            painter.image(
                t.id(),
                r,
                egui::Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0)),
                Color32::WHITE,
            );
        }
        if !space {
            let (pressed, down, released, pos, double) = ui.input(|i| {
                (
                    i.pointer.primary_pressed(),
                    i.pointer.primary_down(),
                    i.pointer.primary_released(),
                    i.pointer.interact_pos(),
                    i.pointer.button_double_clicked(PointerButton::Primary),
                )
            });
            let texel = pos.map(|p| self.canvas.to_texel(p));
            self.tool_input(
                Surface::Canvas,
                resp.hovered() || resp.is_pointer_button_down_on(),
                pressed,
                down,
                released,
                double,
                texel,
            );
        }
        // Brush outline and polygon in progress.
        if let Some(h) = hover
            && rect.contains(h)
            && matches!(self.tool, Tool::Brush | Tool::Eraser | Tool::Snap)
            && let Some(o) = &self.open
        {
            painter.circle_stroke(
                h,
                o.doc.data.settings.brush_radius * self.canvas.zoom,
                UiStroke::new(1.0, Color32::WHITE),
            );
        }
        if !self.polygon.is_empty() {
            let pts: Vec<Pos2> = self
                .polygon
                .iter()
                .map(|p| self.canvas.to_screen(*p))
                .collect();
            painter.add(egui::Shape::line(pts, UiStroke::new(1.5, Color32::YELLOW)));
        }
    }

    /// Turns pointer input on a view into commands for the active tool.
    #[allow(clippy::too_many_arguments, reason = "the pointer state of one frame")]
    fn tool_input(
        &mut self,
        surface: Surface,
        over: bool,
        pressed: bool,
        down: bool,
        released: bool,
        double: bool,
        texel: Option<Vec2>,
    ) {
        match self.tool {
            Tool::Brush | Tool::Eraser | Tool::Snap => {
                if pressed
                    && over
                    && self.stroke_on.is_none()
                    && let Some(t) = texel
                {
                    self.queue.push(Command::StrokeBegin(self.tool, t));
                    self.stroke_on = Some(surface);
                } else if self.stroke_on == Some(surface) {
                    if down && let Some(t) = texel {
                        self.queue.push(Command::StrokeTo(t));
                    }
                    if released || !down {
                        self.queue.push(Command::StrokeEnd);
                        self.stroke_on = None;
                    }
                }
            }
            Tool::Fill => {
                if pressed
                    && over
                    && let Some(t) = texel
                {
                    self.queue.push(Command::Fill(t));
                }
            }
            Tool::Polygon => {
                if double && self.polygon.len() >= 3 {
                    self.queue
                        .push(Command::Polygon(std::mem::take(&mut self.polygon)));
                    self.lasso = false;
                    return;
                }
                if pressed
                    && over
                    && let Some(t) = texel
                {
                    self.polygon.push(t);
                    self.lasso = true;
                    self.stroke_on = Some(surface);
                } else if self.stroke_on == Some(surface) && self.lasso {
                    // Dragging draws a lasso; a click only adds a corner.
                    if down
                        && let (Some(t), Some(last)) = (texel, self.polygon.last())
                        && t.distance(*last) > 1.5
                    {
                        self.polygon.push(t);
                    }
                    if released || !down {
                        self.stroke_on = None;
                        if self.polygon.len() >= 8 {
                            self.queue
                                .push(Command::Polygon(std::mem::take(&mut self.polygon)));
                        }
                        self.lasso = false;
                    }
                }
            }
        }
    }

    fn view_3d(&mut self, ui: &mut egui::Ui, rect: egui::Rect) {
        let resp = ui.interact(rect, egui::Id::unique("view-3d"), Sense::click_and_drag());
        let painter = ui.painter_at(rect);
        if !self.wgpu {
            painter.rect_filled(rect, 0.0, Color32::from_gray(24));
            painter.text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                "3D view needs the wgpu renderer",
                egui::FontId::proportional(14.0),
                Color32::GRAY,
            );
            return;
        }
        let paint_here = self.paint_in_3d && !matches!(self.tool, Tool::Polygon);
        if resp.dragged_by(PointerButton::Secondary)
            || resp.dragged_by(PointerButton::Middle)
            || (!paint_here && resp.dragged_by(PointerButton::Primary))
        {
            let d = resp.drag_delta();
            self.orbit.yaw -= d.x * 0.01;
            self.orbit.pitch = (self.orbit.pitch + d.y * 0.01).clamp(-1.4, 1.4);
        }
        let scroll = ui.input(|i| i.smooth_scroll_delta.y);
        if resp.hovered() && scroll != 0.0 {
            self.orbit.distance = (self.orbit.distance * (-scroll * 0.002).exp()).clamp(0.3, 20.0);
        }
        let ppp = ui.ctx().pixels_per_point();
        let size = [
            (rect.width() * ppp).round().max(1.0) as u32,
            (rect.height() * ppp).round().max(1.0) as u32,
        ];
        let Some(cam) = self.orbit.camera(size[0], size[1]) else {
            return;
        };
        if paint_here && let Some(o) = &self.open {
            let (pressed, down, released, pos) = ui.input(|i| {
                (
                    i.pointer.primary_pressed(),
                    i.pointer.primary_down(),
                    i.pointer.primary_released(),
                    i.pointer.interact_pos(),
                )
            });
            let texel = pos.filter(|p| rect.contains(*p)).and_then(|p| {
                let (x, y) = ((p.x - rect.left()) * ppp, (p.y - rect.top()) * ppp);
                let (_, positions) = o.positions.as_ref()?;
                let topo = &o.scene.topology;
                let (t, b, _) = pick(&cam, positions, &topo.tris, x, y)?;
                let tu = topo.tri_uvs.get(t as usize)?;
                let uv = topo.uvs[tu[0] as usize] * b[0]
                    + topo.uvs[tu[1] as usize] * b[1]
                    + topo.uvs[tu[2] as usize] * b[2];
                let s = o.doc.data.uv_size as f32;
                Some(Vec2::new(uv.x * s, (1.0 - uv.y) * s))
            });
            self.tool_input(
                Surface::View3d,
                resp.hovered(),
                pressed,
                down,
                released,
                false,
                texel,
            );
        }
        let cb = MeshCallback {
            uniforms: view3d::uniforms_for(&cam, self.orbit.target),
            size,
            pending: self.pending3d.clone(),
        };
        painter.add(egui_wgpu::Callback::new_paint_callback(rect, cb));
    }

    fn dialogs(&mut self, ctx: &egui::Context) {
        if let Some(when) = self.recovery {
            let modal = egui::Modal::new(egui::Id::unique("recovery")).show(ctx, |ui| {
                ui.heading("Unsaved work found");
                ui.label(format!(
                    "This project has autosaved changes that were never saved ({}). Restore them?",
                    describe_age(when)
                ));
                ui.horizontal(|ui| {
                    (
                        ui.button("Restore").clicked(),
                        ui.button("Discard").clicked(),
                    )
                })
                .inner
            });
            let (restore, discard) = modal.inner;
            if restore {
                self.recovery = None;
                self.restore_recovery();
            } else if discard {
                self.recovery = None;
                if let Some(o) = &self.open
                    && let Err(e) = project::discard_recovery(&o.doc.project_dir)
                {
                    self.message = Some(e.to_string());
                }
            }
        }
        if self.confirm_close {
            let modal = egui::Modal::new(egui::Id::unique("close")).show(ctx, |ui| {
                ui.heading("Save changes?");
                ui.label("The project has unsaved changes. Unsaved work stays in the recovery file if you close without saving.");
                ui.horizontal(|ui| (ui.button("Save and close").clicked(), ui.button("Close without saving").clicked(), ui.button("Cancel").clicked()))
                    .inner
            });
            let (save, close, cancel) = modal.inner;
            if save {
                self.save();
                if self.open.as_ref().is_some_and(|o| !o.doc.is_dirty()) {
                    self.confirm_close = false;
                    ctx.send_viewport_cmd(egui::ViewportCommand::Close);
                }
            } else if close {
                if let Some(o) = &self.open {
                    // Keep the work recoverable: write the recovery copy now.
                    let _ = project::save(&o.doc.project_dir, &o.doc.data, Slot::Recovery);
                    if let Some(o) = &mut self.open {
                        o.doc.mark_saved();
                    }
                }
                self.confirm_close = false;
                ctx.send_viewport_cmd(egui::ViewportCommand::Close);
            } else if cancel {
                self.confirm_close = false;
            }
        }
    }

    fn restore_recovery(&mut self) {
        let Some(o) = &self.open else {
            return;
        };
        let dir = o.doc.project_dir.clone();
        match project::load(&dir, Slot::Recovery) {
            Ok(data) => {
                let scene = o.scene.clone();
                self.install(dir, data, scene);
                if let Some(o) = &mut self.open {
                    // Restored work is not saved yet: a no-op edit marks it dirty.
                    o.doc.force_dirty();
                }
                self.message = Some("Restored the autosaved work; save to keep it.".into());
            }
            Err(e) => self.message = Some(format!("Could not restore: {e}")),
        }
    }
}

/// Starts renaming a material; a rename still open is committed first, so
/// switching rows never drops what was typed.
fn start_rename(
    rename: &mut Option<(u8, String, bool)>,
    cmds: &mut Vec<Command>,
    id: u8,
    name: &str,
) {
    if let Some((old, text, _)) = rename.take()
        && old != id
    {
        cmds.push(Command::Rename(old, text));
    }
    *rename = Some((id, name.to_string(), false));
}

fn clamp_rect(r: Rect, size: u32) -> Rect {
    r.intersect(Rect::full(size, size))
}

fn describe_age(unix_ms: u64) -> String {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64);
    let mins = now.saturating_sub(unix_ms) / 60_000;
    match mins {
        0 => "less than a minute ago".into(),
        1 => "a minute ago".into(),
        m if m < 120 => format!("{m} minutes ago"),
        m => format!("{} hours ago", m / 60),
    }
}

/// Side of the live preview beside the timeline, points.
const PREVIEW_SIDE: f32 = STRIP_H + 4.0 + PLOT_H;
/// Height of the timeline's per-frame strip, points.
const STRIP_H: f32 = 16.0;
/// Height of the confidence plot under it, points.
const PLOT_H: f32 = 56.0;
const KEY_COLOUR: Color32 = Color32::from_rgb(250, 200, 60);
/// Labelled frames that no propagation scored (a cleared keyframe).
const UNSCORED_COLOUR: Color32 = Color32::from_rgb(120, 160, 220);
const CONFIDENCE_LINE: Color32 = Color32::from_rgb(140, 190, 255);
const IOU_LINE: Color32 = Color32::from_rgb(110, 220, 130);

fn preset_name(p: Preset) -> &'static str {
    PRESETS
        .iter()
        .find(|(q, _)| *q == p)
        .map_or("Medium", |(_, n)| n)
}

/// A propagated frame's confidence as a colour, on a log scale of the
/// doubt left (1 − confidence): green up to 0.005, amber about 0.02, red
/// from 0.1. Confidence is a mean over every chart texel and most texels
/// are sure, so the frames that need a look differ in the second or
/// third decimal.
fn confidence_colour(c: f32) -> Color32 {
    const RED: [f32; 3] = [215.0, 60.0, 50.0];
    const AMBER: [f32; 3] = [235.0, 175.0, 50.0];
    const GREEN: [f32; 3] = [70.0, 185.0, 90.0];
    let c = if c.is_finite() { c } else { 0.0 };
    let doubt = (1.0 - c).clamp(1e-6, 1.0).log10();
    let (worst, best) = (0.1f32.log10(), 0.005f32.log10());
    let t = ((doubt - worst) / (best - worst)).clamp(0.0, 1.0);
    let (a, b, u) = if t < 0.5 {
        (RED, AMBER, t * 2.0)
    } else {
        (AMBER, GREEN, t * 2.0 - 1.0)
    };
    let m = |i: usize| (a[i] + (b[i] - a[i]) * u).round() as u8;
    Color32::from_rgb(m(0), m(1), m(2))
}

/// The lower end of the plot's y axis: 1 minus a round span a little
/// wider than the lowest value's distance from 1.
fn plot_floor(lowest: f32) -> f32 {
    let need = (1.0 - lowest).max(0.0) * 1.25;
    let span = [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0]
        .into_iter()
        .find(|&s| s >= need)
        .unwrap_or(1.0);
    1.0 - span
}

/// What the timeline shows of one frame.
struct FrameInfo {
    labelled: bool,
    key: bool,
    /// 1 on keyframes.
    confidence: Option<f32>,
    iou: Option<f32>,
    /// From the run in progress, not landed yet.
    pending: bool,
}

fn frame_info(o: &Open, f: usize) -> FrameInfo {
    let key = o.doc.is_keyframe(f);
    let labelled = o.doc.data.labels.contains_key(&f);
    let live = o
        .propagation
        .as_ref()
        .and_then(|r| r.live.get(&f))
        .filter(|_| !key);
    match live {
        Some(&(c, iou)) => FrameInfo {
            labelled,
            key,
            confidence: Some(c),
            iou,
            pending: true,
        },
        None => FrameInfo {
            labelled,
            key,
            confidence: if key {
                Some(1.0)
            } else {
                o.doc.data.confidence.get(&f).copied()
            },
            iou: o.doc.truth_iou.get(&f).copied(),
            pending: false,
        },
    }
}

/// The timeline: a cell per frame (keyframes tall and gold, propagated
/// frames coloured by confidence, unlabelled frames empty) over a plot of
/// confidence and, where the scene has ground truth, IoU. Clicking or
/// dragging picks a frame, which is returned.
fn timeline_strip(ui: &mut egui::Ui, o: &Open, width: f32) -> Option<usize> {
    let frames = o.scene.frames().max(1);
    let cur = o.doc.data.view.frame;
    let (rect, resp) = ui.allocate_exact_size(
        UiVec2::new(width, STRIP_H + 4.0 + PLOT_H),
        Sense::click_and_drag(),
    );
    resp.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Group, true, "Timeline"));
    let painter = ui.painter_at(rect);
    let strip = egui::Rect::from_min_size(rect.min, UiVec2::new(rect.width(), STRIP_H));
    let plot = egui::Rect::from_min_max(Pos2::new(rect.left(), strip.bottom() + 4.0), rect.max);
    let x = |f: usize| rect.left() + rect.width() * f as f32 / frames as f32;
    let centre = |f: usize| rect.left() + rect.width() * (f as f32 + 0.5) / frames as f32;
    let frame_at = |px: f32| {
        (((px - rect.left()) / rect.width().max(1.0) * frames as f32).floor() as i64)
            .clamp(0, frames as i64 - 1) as usize
    };
    let infos: Vec<FrameInfo> = (0..frames).map(|f| frame_info(o, f)).collect();

    painter.rect_filled(strip, 2.0, Color32::from_gray(40));
    let gap = if rect.width() / frames as f32 > 4.0 {
        0.5
    } else {
        0.0
    };
    for (f, info) in infos.iter().enumerate() {
        let colour = if info.key {
            KEY_COLOUR
        } else if let Some(c) = info.confidence {
            let c = confidence_colour(c);
            if info.pending {
                c.gamma_multiply(0.55)
            } else {
                c
            }
        } else if info.labelled {
            UNSCORED_COLOUR
        } else {
            continue;
        };
        let top = if info.key {
            strip.top()
        } else {
            strip.top() + 4.0
        };
        let cell = egui::Rect::from_min_max(
            Pos2::new(x(f) + gap, top),
            Pos2::new(x(f + 1) - gap, strip.bottom()),
        );
        painter.rect_filled(cell, 0.0, colour);
    }
    let cur_cell = egui::Rect::from_min_max(
        Pos2::new(x(cur), strip.top()),
        Pos2::new(x(cur + 1), strip.bottom()),
    );
    painter.rect_stroke(
        cur_cell,
        1.0,
        UiStroke::new(1.5, Color32::WHITE),
        egui::StrokeKind::Outside,
    );

    // The plot, scaled to the values shown.
    painter.rect_filled(plot, 2.0, Color32::from_gray(30));
    let lowest = infos
        .iter()
        .flat_map(|i| [i.confidence, i.iou])
        .flatten()
        .fold(1.0f32, f32::min);
    let lo = plot_floor(lowest);
    let y = |v: f32| plot.bottom() - 4.0 - (v - lo) / (1.0 - lo) * (plot.height() - 8.0);
    let small = egui::FontId::proportional(10.0);
    let digits = if 1.0 - lo < 0.1 { 2 } else { 1 };
    for v in [1.0, lo] {
        let label = format!("{v:.digits$}");
        painter.line_segment(
            [Pos2::new(plot.left(), y(v)), Pos2::new(plot.right(), y(v))],
            UiStroke::new(1.0, Color32::from_gray(55)),
        );
        painter.text(
            Pos2::new(plot.left() + 2.0, y(v)),
            egui::Align2::LEFT_CENTER,
            label,
            small.clone(),
            Color32::from_gray(140),
        );
    }
    let mut any_iou = false;
    for (values, colour) in [
        (
            infos.iter().map(|i| i.confidence).collect::<Vec<_>>(),
            CONFIDENCE_LINE,
        ),
        (infos.iter().map(|i| i.iou).collect(), IOU_LINE),
    ] {
        any_iou |= colour == IOU_LINE && values.iter().any(Option::is_some);
        for (f, v) in values.iter().enumerate() {
            let Some(v) = *v else { continue };
            let p = Pos2::new(centre(f), y(v.clamp(lo, 1.0)));
            if let Some(Some(n)) = values.get(f + 1) {
                painter.line_segment(
                    [p, Pos2::new(centre(f + 1), y(n.clamp(lo, 1.0)))],
                    UiStroke::new(1.5, colour),
                );
            }
            painter.circle_filled(p, 1.8, colour);
        }
    }
    // The legend sits in the plot's lower right corner on its own
    // backing, as the lines crowd the top when propagation is sure.
    let mut lx = plot.right() - 4.0;
    let legend: &[(&str, Color32)] = if any_iou {
        &[
            ("IoU vs ground truth", IOU_LINE),
            ("confidence", CONFIDENCE_LINE),
        ]
    } else {
        &[("confidence", CONFIDENCE_LINE)]
    };
    for (text, colour) in legend {
        let galley = painter.layout_no_wrap((*text).to_string(), small.clone(), *colour);
        let r = egui::Rect::from_min_size(
            Pos2::new(lx - galley.size().x, plot.bottom() - 3.0 - galley.size().y),
            galley.size(),
        );
        painter.rect_filled(r.expand(2.0), 2.0, Color32::from_black_alpha(170));
        painter.galley(r.min, galley, *colour);
        lx = r.left() - 10.0;
    }
    painter.line_segment(
        [
            Pos2::new(centre(cur), plot.top()),
            Pos2::new(centre(cur), plot.bottom()),
        ],
        UiStroke::new(1.0, Color32::from_white_alpha(120)),
    );

    let picked = if resp.clicked() || resp.dragged() {
        resp.interact_pointer_pos().map(|p| frame_at(p.x))
    } else {
        None
    };
    if let Some(p) = resp.hover_pos() {
        let f = frame_at(p.x);
        let i = &infos[f];
        let mut text = format!("Frame {f}");
        if i.key {
            text.push_str(" · keyframe");
        } else if let Some(c) = i.confidence {
            text.push_str(&format!(" · confidence {c:.3}"));
        } else if i.labelled {
            text.push_str(" · labelled, not propagated");
        } else {
            text.push_str(" · no labels");
        }
        if let Some(v) = i.iou {
            text.push_str(&format!(" · IoU {v:.3}"));
        }
        if i.pending {
            text.push_str(" (propagating)");
        }
        resp.on_hover_text_at_pointer(text);
    }
    picked
}

/// The message shown when a run's results land.
fn landing_summary(doc: &Document, run: &PropagationRun, p: &Propagation) -> String {
    let landing: Vec<&PropagatedFrame> = p
        .frames
        .iter()
        .filter(|r| !doc.is_keyframe(r.frame))
        .collect();
    let n = landing.len();
    let mut s = format!(
        "Propagated {n} frame{} in {:.1} s ({})",
        if n == 1 { "" } else { "s" },
        run.started.elapsed().as_secs_f32(),
        preset_name(run.preset)
    );
    if let Some(worst) = landing
        .iter()
        .min_by(|a, b| a.confidence.total_cmp(&b.confidence))
    {
        s.push_str(&format!(
            "; lowest confidence {:.3} at frame {}",
            worst.confidence, worst.frame
        ));
    }
    if let Some(f) = p.promote {
        s.push_str(&format!("; frame {f} is now a keyframe"));
    }
    let kept = p.frames.len() - n;
    if kept > 0 {
        s.push_str(&format!(
            "; {kept} frame{} painted meanwhile kept as painted",
            if kept == 1 { "" } else { "s" }
        ));
    }
    let stale = run
        .keyframes
        .iter()
        .any(|(f, m)| doc.data.labels.get(f).is_none_or(|(l, _)| l != m));
    if stale {
        s.push_str(". Keyframes were edited while it ran: propagate again to carry those edits");
    }
    s.push_str(". Undo reverts it.");
    s
}

/// The layer job's cache folder of a project.
fn layer_cache(project_dir: &Path) -> PathBuf {
    project_dir.join("cache").join("layers")
}

/// Resolves what `fvv studio <path>` opens: the project folder, its data and its scene.
fn open_project(path: &Path) -> Result<(PathBuf, ProjectData, Arc<Scene>), String> {
    if path.join("project.json").exists()
        || (path.join("recovery.json").exists() && !path.join("scene.json").exists())
    {
        let dir = path.to_path_buf();
        let data = match project::load(&dir, Slot::Main) {
            Ok(d) => d,
            Err(e) => return Err(format!("Could not open the project: {e}")),
        };
        let scene_dir = project::resolve_scene_path(&dir, &data.scene);
        let scene = Scene::open(&scene_dir)
            .map_err(|e| format!("The project's scene could not be opened: {e}"))?;
        check_uv(&data, &scene)?;
        return Ok((dir, data, Arc::new(scene)));
    }
    let scene = Scene::open(path).map_err(|e| format!("Could not open the scene: {e}"))?;
    let dir = default_project_dir(&scene.root);
    if dir.join("project.json").exists() {
        return open_project(&dir);
    }
    let data = ProjectData {
        scene: project::relative_scene_path(&dir, &scene.root),
        uv_size: DEFAULT_UV_SIZE,
        materials: Vec::new(),
        labels: Default::default(),
        confidence: Default::default(),
        settings: Settings::default(),
        view: ViewState::default(),
    };
    Ok((dir, data, Arc::new(scene)))
}

fn check_uv(data: &ProjectData, _scene: &Scene) -> Result<(), String> {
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

impl eframe::App for StudioApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        if ctx.input(|i| i.viewport().close_requested())
            && self.open.as_ref().is_some_and(|o| o.doc.is_dirty())
        {
            ctx.send_viewport_cmd(egui::ViewportCommand::CancelClose);
            self.confirm_close = true;
        }
        self.poll_jobs(&ctx);
        self.shortcuts(ui);
        egui::Panel::top("toolbar").show(ui, |ui| self.top_bar(ui));
        egui::Panel::bottom("status").show(ui, |ui| self.status_bar(ui));
        egui::Panel::bottom("timeline").show(ui, |ui| self.timeline(ui));
        egui::Panel::left("materials")
            .exact_size(240.0)
            .show(ui, |ui| self.materials_panel(ui));
        egui::CentralPanel::default().show(ui, |ui| {
            let full = ui.available_rect_before_wrap();
            let (left, right) = if self.wgpu {
                let mid = full.center().x;
                (
                    egui::Rect::from_min_max(full.min, Pos2::new(mid - 2.0, full.max.y)),
                    Some(egui::Rect::from_min_max(
                        Pos2::new(mid + 2.0, full.min.y),
                        full.max,
                    )),
                )
            } else {
                (full, None)
            };
            self.uv_canvas(ui, left);
            if let Some(r) = right {
                self.view_3d(ui, r);
            }
        });
        self.poll_propagation(&ctx);
        self.apply_queue();
        self.refresh_overlay(&ctx);
        self.dialogs(&ctx);
    }
}

/// Runs the studio in a window.
pub fn run(path: Option<PathBuf>) -> anyhow::Result<()> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1400.0, 860.0])
            .with_title("fvv studio"),
        ..Default::default()
    };
    eframe::run_native(
        "fvv studio",
        options,
        Box::new(move |cc| Ok(Box::new(StudioApp::new(cc, path.as_deref())))),
    )
    .map_err(|e| anyhow::anyhow!("the studio window could not start: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plot_floor_leaves_room_below_the_lowest_value() {
        assert!((plot_floor(1.0) - 0.99).abs() < 1e-6);
        assert!((plot_floor(0.984) - 0.98).abs() < 1e-6);
        assert!((plot_floor(0.93) - 0.9).abs() < 1e-6);
        assert_eq!(plot_floor(0.3), 0.0);
        for v in [0.0, 0.2, 0.5, 0.91, 0.999] {
            assert!(plot_floor(v) <= v, "{v}");
        }
    }

    #[test]
    fn confidence_colours_run_from_red_to_green() {
        let c = |v: f32| confidence_colour(v).to_array();
        let (sure, unsure, wrong) = (c(0.999), c(0.98), c(0.8));
        assert!(sure[1] > sure[0], "sure is green: {sure:?}");
        assert!(wrong[0] > 2 * wrong[1], "wrong is red: {wrong:?}");
        assert!(
            unsure[0] > sure[0] && unsure[1] > wrong[1],
            "amber between: {unsure:?}"
        );
        assert_eq!(c(f32::NAN), c(0.0), "no value is no confidence");
    }
}
