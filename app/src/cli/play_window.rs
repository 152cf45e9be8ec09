//! `fvv play <pkg>` in a window: the embedded player on eframe's wgpu
//! device, drawing into a texture the window shows. Drag to orbit, scroll
//! to zoom, right-drag to turn the light (relit), Space to play or pause,
//! the scrub bar to seek, and a camera list to jump to a capture camera's
//! view.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use glam::Vec3;

use fvv_core::camera::Camera;
use fvv_player::LAYERED_TARGET_FORMAT;

use super::play::{AnyPlayer, PlayArgs, viewer};

/// Orbit around a target: yaw and pitch in radians, distance in metres.
#[derive(Debug, Clone, Copy)]
struct Orbit {
    target: Vec3,
    yaw: f32,
    pitch: f32,
    distance: f32,
    fov_y: f32,
}

impl Orbit {
    fn from_camera(c: &Camera, target: Vec3) -> Self {
        let d = c.centre() - target;
        let distance = d.length().max(1e-3);
        Self {
            target,
            yaw: d.x.atan2(d.z),
            pitch: (d.y / distance).clamp(-1.0, 1.0).asin(),
            distance,
            fov_y: 2.0 * (0.5 * c.height as f32 / c.fy).atan(),
        }
    }

    fn camera(&self, width: u32, height: u32) -> Option<Camera> {
        let (sy, cy) = self.pitch.sin_cos();
        let (sx, cx) = self.yaw.sin_cos();
        let eye = self.target + Vec3::new(sx * cy, sy, cx * cy) * self.distance;
        Camera::look_at(
            "orbit",
            width.max(1),
            height.max(1),
            self.fov_y,
            eye,
            self.target,
        )
        .ok()
    }
}

struct PlayApp {
    player: AnyPlayer,
    device: wgpu::Device,
    queue: wgpu::Queue,
    renderer: std::sync::Arc<egui::mutex::RwLock<egui_wgpu::Renderer>>,
    target: Option<(wgpu::Texture, wgpu::TextureView, egui::TextureId)>,
    orbit: Orbit,
    frame: u32,
    playing: bool,
    /// Playback position in frames, advanced by wall time.
    clock: f64,
    last: Instant,
    status: String,
    /// Whether the device multisamples the layered view (the toggle shows
    /// only then).
    msaa_supported: bool,
}

impl PlayApp {
    fn ensure_target(&mut self, w: u32, h: u32) -> Option<egui::TextureId> {
        if let Some((t, _, id)) = &self.target
            && t.width() == w
            && t.height() == h
        {
            return Some(*id);
        }
        let texture = self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("play_view"),
            size: wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: LAYERED_TARGET_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let mut r = self.renderer.write();
        let id = match &self.target {
            Some((_, _, id)) => {
                r.update_egui_texture_from_wgpu_texture(
                    &self.device,
                    &view,
                    wgpu::FilterMode::Linear,
                    *id,
                );
                *id
            }
            None => r.register_native_texture(&self.device, &view, wgpu::FilterMode::Linear),
        };
        drop(r);
        self.target = Some((texture, view, id));
        Some(id)
    }

    fn draw(&mut self, w: u32, h: u32) -> Option<egui::TextureId> {
        let id = self.ensure_target(w, h)?;
        let cam = self.orbit.camera(w, h)?;
        let (_, view, _) = self.target.as_ref()?;
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("play"),
            });
        if let Err(e) = self.player.encode(&self.queue, &mut enc, &cam, view) {
            self.status = e.to_string();
            return None;
        }
        self.queue.submit([enc.finish()]);
        Some(id)
    }
}

impl eframe::App for PlayApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        let count = self.player.info().manifest.frame_count;
        let fps = f64::from(self.player.info().manifest.frame_rate);
        let now = Instant::now();
        let dt = now.duration_since(self.last).as_secs_f64();
        self.last = now;
        if ctx.input(|i| i.key_pressed(egui::Key::Space)) {
            self.playing = !self.playing;
        }
        // Playback moves on only once the frame asked for is on screen, so
        // a loader slower than the frame rate slows playback (as a video
        // player buffers) instead of being asked for ever newer frames.
        if self.playing && self.player.shown() == Some(self.frame) {
            self.clock = (self.clock + dt * fps) % f64::from(count.max(1));
            self.frame = self.clock as u32;
        }
        // Never block the window: a frame not yet loaded keeps the last one.
        if let Err(e) = self.player.show(&self.queue, self.frame, Duration::ZERO) {
            self.status = e.to_string();
        }
        egui::Panel::bottom("transport").show(ui, |ui| {
            ui.horizontal(|ui| {
                let label = if self.playing { "Pause" } else { "Play" };
                if ui.button(label).on_hover_text("Space").clicked() {
                    self.playing = !self.playing;
                }
                let mut f = self.frame;
                let slider = egui::Slider::new(&mut f, 0..=count.saturating_sub(1)).text("frame");
                if ui.add(slider).changed() {
                    self.frame = f;
                    self.clock = f64::from(f);
                }
                if self.msaa_supported
                    && let AnyPlayer::Layered(p) = &mut self.player
                {
                    let mut on = p.samples() > 1;
                    let tip = "Draw with 4× multisampling: anti-aliased silhouettes";
                    if ui
                        .checkbox(&mut on, "Anti-alias")
                        .on_hover_text(tip)
                        .changed()
                    {
                        let n = if on {
                            fvv_player::layered::MSAA_SAMPLES
                        } else {
                            1
                        };
                        if let Err(e) = p.set_samples(n) {
                            self.status = e.to_string();
                        }
                    }
                }
                egui::ComboBox::from_id_salt("camera")
                    .selected_text("Go to camera")
                    .show_ui(ui, |ui| {
                        let cams: Vec<Camera> = self.player.cameras().to_vec();
                        for c in &cams {
                            if ui.selectable_label(false, &c.name).clicked() {
                                self.orbit = Orbit::from_camera(c, self.orbit.target);
                            }
                        }
                    });
                let shown = self
                    .player
                    .shown()
                    .map_or("loading".into(), |s| format!("frame {s}"));
                ui.label(format!(
                    "{shown} · {} · ring {} · {}",
                    self.player.describe(),
                    self.player.stream().resident(),
                    self.status
                ));
            });
        });
        egui::CentralPanel::default().show(ui, |ui| {
            let rect = ui.available_rect_before_wrap();
            let resp = ui.allocate_rect(rect, egui::Sense::drag());
            if resp.dragged_by(egui::PointerButton::Primary) {
                let d = resp.drag_delta();
                self.orbit.yaw -= d.x * 0.01;
                self.orbit.pitch = (self.orbit.pitch + d.y * 0.01).clamp(-1.5, 1.5);
            }
            // Relit: a right-drag turns the first light about the figure.
            if resp.dragged_by(egui::PointerButton::Secondary)
                && let AnyPlayer::Relit(p) = &mut self.player
            {
                let d = resp.drag_delta();
                let mut lighting = p.lighting().clone();
                if let Some(l) = lighting.lights.first_mut() {
                    let yaw = glam::Quat::from_rotation_y(d.x * 0.01);
                    let right = Vec3::Y.cross(l.direction).normalize_or(Vec3::X);
                    let pitch = glam::Quat::from_axis_angle(right, -d.y * 0.01);
                    l.direction = (yaw * pitch * l.direction).normalize_or(Vec3::Y);
                }
                if let Err(e) = p.set_lighting(&self.queue, lighting) {
                    self.status = e.to_string();
                }
            }
            if resp.hovered() {
                let scroll = ctx.input(|i| i.smooth_scroll_delta.y);
                self.orbit.distance = (self.orbit.distance * (-scroll * 0.002).exp()).max(0.05);
            }
            let ppp = ctx.pixels_per_point();
            let (w, h) = ((rect.width() * ppp) as u32, (rect.height() * ppp) as u32);
            if w > 0
                && h > 0
                && self.player.shown().is_some()
                && let Some(id) = self.draw(w, h)
            {
                ui.painter().image(
                    id,
                    rect,
                    egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0)),
                    egui::Color32::WHITE,
                );
            }
        });
        if self.player.shown() != Some(self.frame) {
            // Waiting for the loader: look again soon without spinning.
            ctx.request_repaint_after(Duration::from_millis(15));
        } else if self.playing {
            ctx.request_repaint();
        }
    }
}

pub(super) fn run(a: &PlayArgs) -> Result<()> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1000.0, 760.0])
            .with_title(format!("fvv play — {}", a.package.display())),
        ..Default::default()
    };
    let path = a.package.clone();
    let ring = a.ring;
    let (upload, mode, backdrop, msaa) = (a.upload, a.mode, !a.no_backdrop, a.msaa);
    // The starting view: what `--camera` names, or the novel default.
    let start = PlayArgs {
        package: a.package.clone(),
        headless: true,
        camera: a.camera.clone(),
        scene: a.scene.clone(),
        frames: None,
        out: None,
        width: a.width,
        height: a.height,
        ring: a.ring,
        loops: 1,
        backend: a.backend,
        upload: a.upload,
        msaa: false,
        mode: a.mode,
        no_backdrop: a.no_backdrop,
        json: false,
    };
    eframe::run_native(
        "fvv play",
        options,
        Box::new(move |cc| {
            let rs = cc
                .wgpu_render_state
                .as_ref()
                .context("fvv play needs eframe's wgpu renderer")?;
            let mut player = AnyPlayer::open(&rs.device, &path, ring, mode, upload, backdrop)?;
            let msaa_supported = fvv_player::layered::msaa_supported(&rs.adapter)
                && matches!(player, AnyPlayer::Layered(_));
            if let AnyPlayer::Layered(p) = &mut player
                && msaa
            {
                if !msaa_supported {
                    return Err("--msaa: this device cannot multisample the player's view".into());
                }
                p.set_samples(fvv_player::layered::MSAA_SAMPLES)?;
            }
            let b = player.info().manifest.geometry.bounds;
            let target = (b.min + b.max) * 0.5;
            let cam = viewer(&player, &start)?;
            Ok(Box::new(PlayApp {
                orbit: Orbit::from_camera(&cam, target),
                player,
                device: rs.device.clone(),
                queue: rs.queue.clone(),
                renderer: rs.renderer.clone(),
                target: None,
                frame: 0,
                playing: true,
                clock: 0.0,
                last: Instant::now(),
                status: String::new(),
                msaa_supported,
            }))
        }),
    )
    .map_err(|e| anyhow::anyhow!("the player window could not start: {e}"))
}
