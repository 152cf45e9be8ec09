//! `fvv studio`: the material segmentation editor.
//!
//! The app holds a [`Document`] (materials, label maps, settings) with an
//! undo stack. Panels ([`panels`]) read the state and push
//! [`AppCommand`]s: document edits and app actions (save, start or cancel
//! a job, restore recovery). [`StudioApp::apply`] is the one place that
//! carries them out, once per frame, so its checks are testable without
//! the UI ([`StudioApp::headless`]). Long work (building the top layers,
//! propagating labels, saving, autosaving) runs as [`jobs::Job`]s on named
//! worker threads that wake the UI when they have news. The 3D view uses
//! wgpu when eframe provides it; without it the app still runs, with the
//! UV canvas only.
//!
//! Rule: the studio depends on `fvv-core`, `fvv-player`'s GPU relighting
//! pass and egui/eframe/wgpu (clap only to name [`RelightOn`]'s values);
//! it never imports from the command line or the reports.

mod commands;
pub mod document;
pub mod jobs;
mod open;
mod overlay;
mod panels;
mod played;
mod propagation;
mod relight;
pub mod view3d;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use glam::{Vec2, Vec3};
use image::RgbaImage;

use fvv_core::flow::Preset;
use fvv_core::labels::LabelMap;
use fvv_core::paint::Rect;
use fvv_core::sequence::Sequence;

pub use commands::AppCommand;
pub use document::{Command, Document, PropagatedFrame, Propagation, Tool};
use jobs::{Job, LayerMsg, Saved, Wake};
pub use open::default_project_dir;
pub use panels::canvas::CanvasView;
use panels::canvas::Surface;
pub use played::{layered_params, render_params};
use propagation::PropagationRun;
pub use relight::{CpuRelit, EYE_EVERY, GpuRelit, InputIds, RelightStats, RelitSource, ViewMode};
use view3d::{MeshResources, Orbit, SharedPending};

/// How often unsaved changes are copied to the recovery file.
pub const AUTOSAVE_EVERY: Duration = Duration::from_secs(30);
/// Default label map size for a new project.
pub const DEFAULT_UV_SIZE: u32 = 1024;

/// An open project and everything derived from it.
/// The texels one propagated frame's labels were unsure of: row-major
/// index and 255 × doubt.
type Doubt = Arc<Vec<(u32, u8)>>;

struct Open {
    doc: Document,
    seq: Arc<Sequence>,
    tops: Vec<Option<Arc<RgbaImage>>>,
    /// The UV chart of every triangle.
    charts: Vec<u32>,
    /// Frames whose top layer could not be built, and why.
    failed: Vec<(usize, String)>,
    layers: Option<Job<LayerMsg>>,
    overlay: RgbaImage,
    texture: Option<egui::TextureHandle>,
    overlay_frame: Option<usize>,
    dirty: Rect,
    positions: Option<(usize, Vec<Vec3>)>,
    empty_guide: RgbaImage,
    empty_labels: LabelMap,
    propagation: Option<PropagationRun>,
    /// Why the timeline plots no IoU although the scene has ground truth.
    truth_note: Option<String>,
    /// The frame the last propagation run finished last, and its preview.
    preview: Option<(usize, egui::TextureHandle)>,
    /// View modes of the 3D view and the relighting jobs behind them.
    relight: relight::Relight,
    /// The *As played* mode's layers.
    played: played::Played,
    /// Per propagated frame, the texels the last propagation doubted
    /// ([`fvv_core::propagate::FrameResult::doubt`]); a frame's entry goes
    /// when its labels are edited.
    doubt: std::collections::HashMap<usize, Doubt>,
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
    /// The UV chart of the last surface point a 3D stroke passed over.
    stroke_chart: Option<u32>,
    paint_in_3d: bool,
    /// Tint the overlay where propagation was unsure.
    show_doubt: bool,
    orbit: Orbit,
    wgpu: bool,
    /// The UI's context (headless tests have none).
    ctx: Option<egui::Context>,
    wake: Wake,
    pending3d: SharedPending,
    /// Material being renamed, its edited name, and whether the field got focus yet.
    rename: Option<(u8, String, bool)>,
    recovery: Option<u64>,
    confirm_close: bool,
    /// The explicit save in progress, and whether another was asked for meanwhile.
    save: Option<Job<Saved>>,
    save_again: bool,
    /// Close the window once the save in progress has succeeded.
    close_after_save: bool,
    autosave: Option<Job<Saved>>,
    last_autosave: Instant,
    /// The window title last sent.
    title: String,
    /// A project whose scene was not found, and the new place being typed.
    relocate: Option<(PathBuf, String)>,
    /// The folder dialog being shown, and what for.
    dialog: Option<(jobs::Pick, Job<Option<PathBuf>>)>,
    /// A package export running, and where it writes.
    export: Option<(PathBuf, Job<jobs::Exported>)>,
    /// The modes the next export writes.
    export_kind: jobs::ExportKind,
    queue: Vec<AppCommand>,
    /// Propagation speed against accuracy.
    preset: Preset,
    /// The wgpu device eframe draws with, for the relit preview.
    gpu: Option<GpuDevice>,
    /// Where the relit preview is computed.
    relight_on: RelightOn,
}

/// Where the relit preview is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum RelightOn {
    /// The WGSL pass on a hardware GPU, the CPU reference on a software
    /// rasteriser (there the CPU's cached factors are faster).
    #[default]
    Auto,
    /// The CPU reference.
    Cpu,
    /// The WGSL pass on the window's device, whatever it is.
    Gpu,
}

/// The window's wgpu device and what its adapter is.
#[derive(Clone)]
struct GpuDevice {
    device: wgpu::Device,
    queue: wgpu::Queue,
    name: String,
    software: bool,
}

impl StudioApp {
    /// Creates the app and opens `path` (a project folder or a scene) if given.
    pub fn new(cc: &eframe::CreationContext<'_>, path: Option<&Path>) -> Self {
        let gpu = cc.wgpu_render_state.as_ref().map(|rs| {
            let samples = view3d::msaa_samples(&rs.adapter);
            let res = MeshResources::new(&rs.device, rs.target_format, samples);
            rs.renderer.write().callback_resources.insert(res);
            let info = rs.adapter.get_info();
            GpuDevice {
                device: rs.device.clone(),
                queue: rs.queue.clone(),
                name: info.name,
                software: info.device_type == wgpu::DeviceType::Cpu,
            }
        });
        let ctx = cc.egui_ctx.clone();
        let mut app = Self::blank(Some(ctx), gpu.is_some());
        app.gpu = gpu;
        if let Some(p) = path {
            app.open_path(p);
        }
        app
    }

    /// The app without a window: commands and jobs run as in the editor,
    /// driven by [`StudioApp::process`] (for tests of the app's logic).
    pub fn headless(path: Option<&Path>) -> Self {
        let mut app = Self::blank(None, false);
        if let Some(p) = path {
            app.open_path(p);
        }
        app
    }

    fn blank(ctx: Option<egui::Context>, wgpu: bool) -> Self {
        let wake: Wake = match &ctx {
            Some(c) => {
                let c = c.clone();
                Arc::new(move || c.request_repaint())
            }
            None => jobs::no_wake(),
        };
        Self {
            open: None,
            message: None,
            tool: Tool::Brush,
            canvas: CanvasView {
                zoom: 1.0,
                pan: Vec2::ZERO,
                rect: egui::Rect::from_min_size(egui::Pos2::ZERO, egui::Vec2::splat(512.0)),
            },
            fit_pending: true,
            polygon: Vec::new(),
            lasso: false,
            stroke_on: None,
            stroke_chart: None,
            paint_in_3d: false,
            show_doubt: false,
            orbit: Orbit {
                yaw: 0.5,
                pitch: 0.15,
                distance: 3.2,
                target: Vec3::new(0.0, 0.95, 0.0),
            },
            wgpu,
            ctx,
            wake,
            pending3d: SharedPending::default(),
            rename: None,
            recovery: None,
            confirm_close: false,
            save: None,
            export: None,
            export_kind: jobs::ExportKind::default(),
            save_again: false,
            close_after_save: false,
            autosave: None,
            last_autosave: Instant::now(),
            title: String::new(),
            relocate: None,
            dialog: None,
            queue: Vec::new(),
            preset: Preset::Medium,
            gpu: None,
            relight_on: RelightOn::Auto,
        }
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

    /// Every frame's top layer has been built or has failed.
    #[must_use]
    pub fn layers_done(&self) -> bool {
        self.open.as_ref().is_some_and(|o| o.layers.is_none())
    }

    /// A propagation run is going, or its results have not landed yet.
    #[must_use]
    pub fn propagating(&self) -> bool {
        self.open.as_ref().is_some_and(|o| o.propagation.is_some())
    }

    /// A project was found whose scene is not where it says: the artist
    /// is asked for the new place.
    #[must_use]
    pub fn asks_for_scene(&self) -> bool {
        self.relocate.is_some()
    }

    /// An explicit save is being written.
    #[must_use]
    pub fn saving(&self) -> bool {
        self.save.is_some()
    }

    /// Chooses the modes the next export writes.
    pub fn set_export_kind(&mut self, kind: jobs::ExportKind) {
        self.export_kind = kind;
    }

    /// A package export is running or its result has not landed yet.
    #[must_use]
    pub fn exporting(&self) -> bool {
        self.export.is_some()
    }

    /// The texels the last propagation doubted on `frame` (index, 255 ×
    /// doubt), while its labels are as propagated.
    #[must_use]
    pub fn doubt(&self, frame: usize) -> Option<&[(u32, u8)]> {
        self.open.as_ref()?.doubt.get(&frame).map(|d| d.as_slice())
    }

    /// The UV overlay's pixel at texel (x, y) as last composed.
    #[must_use]
    pub fn overlay_pixel(&self, x: u32, y: u32) -> Option<[u8; 4]> {
        let o = self.open.as_ref()?;
        (x < o.overlay.width() && y < o.overlay.height()).then(|| o.overlay.get_pixel(x, y).0)
    }

    /// The UV canvas transform of the last frame.
    #[must_use]
    pub fn canvas(&self) -> CanvasView {
        self.canvas
    }

    /// Queues a command, carried out by the next [`StudioApp::process`]
    /// (every frame in the editor).
    pub fn push(&mut self, cmd: impl Into<AppCommand>) {
        self.queue.push(cmd.into());
    }

    /// One frame's work apart from drawing: take what the jobs reported,
    /// carry out the queued commands, land a finished propagation.
    pub fn process(&mut self) {
        self.poll_jobs();
        self.apply_queue();
        self.poll_propagation(u64::MAX);
        self.refresh_relight();
        self.refresh_played();
    }

    /// Where the relit preview of projects opened from now on is computed.
    pub fn set_relight_on(&mut self, on: RelightOn) {
        self.relight_on = on;
    }

    /// Where relit textures come from: the WGSL pass of `fvv-player` on
    /// the window's device, or the CPU reference (see [`RelightOn`]).
    fn relit_source(&self) -> Box<dyn RelitSource> {
        match (&self.gpu, self.relight_on) {
            (Some(g), RelightOn::Gpu)
            | (
                Some(
                    g @ GpuDevice {
                        software: false, ..
                    },
                ),
                RelightOn::Auto,
            ) => Box::new(GpuRelit::new(
                g.device.clone(),
                g.queue.clone(),
                g.name.clone(),
            )),
            _ => Box::new(CpuRelit::default()),
        }
    }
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
        self.poll_jobs();
        self.shortcuts(ui);
        self.panels(ui);
        // After the panels: a Cancel clicked this frame wins over results
        // that arrived meanwhile.
        self.apply_queue();
        self.poll_propagation(ctx.cumulative_frame_nr());
        self.refresh_overlay(&ctx);
        self.refresh_played();
        // A view change waiting for its turn to be shaded, or an estimate
        // that has just finished and is queued to land: come back.
        if self.refresh_relight() || !self.queue.is_empty() {
            ctx.request_repaint();
        }
        self.dialogs(&ctx);
        let title = window_title(
            self.open
                .as_ref()
                .map(|o| (o.doc.project_dir.as_path(), o.doc.is_dirty())),
        );
        if title != self.title {
            ctx.send_viewport_cmd(egui::ViewportCommand::Title(title.clone()));
            self.title = title;
        }
        if self.close_after_save && !self.saving() {
            self.close_after_save = false;
            if self.open.as_ref().is_some_and(|o| !o.doc.is_dirty()) {
                ctx.send_viewport_cmd(egui::ViewportCommand::Close);
            }
        }
        if self.open.as_ref().is_some_and(|o| o.doc.is_dirty()) {
            // Wake for the autosave even when nothing else happens.
            ctx.request_repaint_after(AUTOSAVE_EVERY);
        }
    }
}

/// The window title: the project's folder name, `*` while it has unsaved
/// changes.
fn window_title(project: Option<(&Path, bool)>) -> String {
    match project {
        Some((dir, dirty)) => {
            let name = dir.file_name().map_or_else(
                || dir.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            format!("{name}{} — fvv studio", if dirty { " *" } else { "" })
        }
        None => "fvv studio".into(),
    }
}

/// Runs the studio in a window on `path`; `scene` is a project's scene at
/// a new place.
pub fn run(
    path: Option<PathBuf>,
    scene: Option<PathBuf>,
    relight_on: RelightOn,
) -> anyhow::Result<()> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1400.0, 860.0])
            .with_title("fvv studio"),
        ..Default::default()
    };
    eframe::run_native(
        "fvv studio",
        options,
        Box::new(move |cc| {
            let mut app = StudioApp::new(cc, None);
            app.set_relight_on(relight_on);
            match (&path, &scene) {
                (Some(p), Some(s)) => app.open_with_scene(p, s),
                (Some(p), None) => app.open_path(p),
                _ => {}
            }
            Ok(Box::new(app))
        }),
    )
    .map_err(|e| anyhow::anyhow!("the studio window could not start: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn title_names_the_project_and_marks_unsaved_changes() {
        let dir = Path::new("/captures/take1.fvvproj");
        assert_eq!(
            window_title(Some((dir, false))),
            "take1.fvvproj — fvv studio"
        );
        assert_eq!(
            window_title(Some((dir, true))),
            "take1.fvvproj * — fvv studio"
        );
        assert_eq!(window_title(None), "fvv studio");
    }
}
