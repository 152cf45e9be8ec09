//! `fvv studio`: the material segmentation editor.
//!
//! The app holds a [`Document`] (materials, label maps, settings) with an
//! undo stack. Panels read the document and push [`Command`]s; `apply_queue`
//! is the one place that applies them each frame, then redraws only what
//! changed. Long jobs (building the top layers, autosave) run on named
//! worker threads. The 3D view uses wgpu when eframe provides it; without
//! it the app still runs, with the UV canvas only.

pub mod document;
pub mod jobs;
pub mod view3d;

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

use fvv_core::labels::LabelMap;
use fvv_core::paint::{Rect, compose_overlay};
use fvv_core::project::{self, ProjectData, Settings, Slot, ViewState};
use fvv_core::raster::pick;
use fvv_core::scene::Scene;

pub use document::{Command, Document, Tool};
use jobs::{LayerJob, LayerMsg};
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
        let job = LayerJob::start(scene.clone(), uv, dir.join("cache").join("layers"), frame);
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
        let mut f = o.doc.data.view.frame;
        ui.horizontal(|ui| {
            ui.label("Frame");
            let r = ui.add(
                egui::Slider::new(&mut f, 0..=frames.saturating_sub(1)).text("of the sequence"),
            );
            if r.changed() {
                self.queue.push(Command::SetFrame(f));
            }
        });
        // Marks: labelled frames (thin) and keyframes (tall).
        let (rect, _) =
            ui.allocate_exact_size(UiVec2::new(ui.available_width(), 14.0), Sense::hover());
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 2.0, Color32::from_gray(40));
        let x = |fr: usize| rect.left() + rect.width() * (fr as f32 + 0.5) / frames.max(1) as f32;
        for (&fr, (_, key)) in &o.doc.data.labels {
            let h = if *key {
                rect.height()
            } else {
                rect.height() * 0.5
            };
            let col = if *key {
                Color32::from_rgb(250, 200, 60)
            } else {
                Color32::from_rgb(120, 160, 220)
            };
            painter.line_segment(
                [
                    Pos2::new(x(fr), rect.bottom() - h),
                    Pos2::new(x(fr), rect.bottom()),
                ],
                UiStroke::new(2.0, col),
            );
        }
        painter.circle_filled(
            Pos2::new(x(o.doc.data.view.frame), rect.center().y),
            3.0,
            Color32::WHITE,
        );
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
