//! The relighting panel: the preview's light (a gizmo on a sphere and a
//! strength), the detail cutoff σ, the automatic estimate, and each
//! material's k_d, i_s and ρ; and the 3D view's mode selector.

use egui::{Color32, Pos2, Sense, Stroke};
use glam::Vec3;

use fvv_core::relight::{Light, Lighting};

use crate::studio::{AppCommand, Command, StudioApp, ViewMode};

/// Side of the light gizmo, points.
const GIZMO: f32 = 120.0;

/// The view's axes: right, up, and towards the viewer.
fn view_basis(back: Vec3) -> (Vec3, Vec3, Vec3) {
    let right = Vec3::Y.cross(back).try_normalize().unwrap_or(Vec3::X);
    let up = back.cross(right);
    (right, up, back)
}

/// The direction towards a point of the gizmo's disk (`d` in units of its
/// radius, y down as on screen), on the hemisphere facing the viewer;
/// outside the disk, on its rim.
#[must_use]
pub fn gizmo_direction(d: egui::Vec2, back: Vec3) -> Vec3 {
    let (right, up, back) = view_basis(back);
    let (mut u, mut v) = (d.x, -d.y);
    let r2 = u * u + v * v;
    if r2 > 1.0 {
        let r = r2.sqrt();
        u /= r;
        v /= r;
    }
    let z = (1.0 - u * u - v * v).max(0.0).sqrt();
    (right * u + up * v + back * z).normalize_or(back)
}

/// Where a direction shows on the gizmo (units of its radius, y down) and
/// whether it faces the viewer.
fn gizmo_point(dir: Vec3, back: Vec3) -> (egui::Vec2, bool) {
    let (right, up, back) = view_basis(back);
    (
        egui::vec2(dir.dot(right), -dir.dot(up)),
        dir.dot(back) >= 0.0,
    )
}

/// A slider with its label before it; true when its drag ended.
fn labelled_slider(
    ui: &mut egui::Ui,
    name: &str,
    value: &mut f32,
    range: std::ops::RangeInclusive<f32>,
    log: bool,
) -> (bool, bool) {
    let mut out = (false, false);
    ui.horizontal(|ui| {
        let label = ui.label(name);
        let r = ui
            .add(
                egui::Slider::new(value, range)
                    .logarithmic(log)
                    .fixed_decimals(if log { 1 } else { 3 }),
            )
            .labelled_by(label.id);
        out = (r.changed(), r.drag_stopped());
    });
    out
}

impl StudioApp {
    /// The view-mode selector: above the 3D view, or in this panel when
    /// there is no 3D view.
    pub(in crate::studio) fn view_modes(&mut self, ui: &mut egui::Ui) {
        let current = self.view_mode();
        for (mode, name) in ViewMode::ALL {
            // The player's renderer needs the window's wgpu device.
            if mode == ViewMode::Played && !self.wgpu {
                continue;
            }
            let b = ui.selectable_label(current == mode, name);
            let b = if mode == ViewMode::Played {
                b.on_hover_text(
                    "Drawn by the player from this frame's layers, as a layered export \
                     blends them (before block compression)",
                )
            } else {
                b
            };
            if b.clicked() {
                self.set_view_mode(mode);
            }
        }
        if self
            .open
            .as_ref()
            .is_some_and(|o| o.relight.busy() || (current == ViewMode::Played && o.played.busy()))
        {
            ui.spinner();
        }
        if current == ViewMode::Played
            && let Some(e) = self.played_error()
        {
            ui.colored_label(egui::Color32::from_rgb(230, 120, 90), e);
        }
    }

    pub(in crate::studio) fn relight_panel(&mut self, ui: &mut egui::Ui) {
        ui.heading("Relighting");
        if !self.wgpu {
            ui.horizontal_wrapped(|ui| self.view_modes(ui));
            ui.separator();
        }
        let Some(o) = &self.open else {
            return;
        };
        let relight = o.doc.data.relight.clone();
        // Cutoffs up to a quarter of the atlas (the default is a sixteenth).
        let max_sigma = (o.doc.data.uv_size as f32 / 4.0).max(64.0);
        let mats = o.doc.data.materials.clone();
        let estimating = o.relight.estimate_job().map(|j| {
            (
                j.progress().fraction(),
                j.progress().done(),
                j.progress().total(),
            )
        });
        let mut frames = o.relight.estimate_frames;
        let back = self.orbit.back();
        let mut cmds: Vec<AppCommand> = Vec::new();
        egui::ScrollArea::vertical().show(ui, |ui| {
            // Label, slider and value on one line within the panel.
            ui.spacing_mut().slider_width = (ui.available_width() - 130.0).max(60.0);
            ui.label("Light (drag on the sphere)");
            let mut lighting = relight.lighting.clone();
            // The gizmo moves the first light; a project without one gets it.
            let light = lighting
                .lights
                .first()
                .or(Lighting::default().lights.first())
                .copied()
                .unwrap_or(Light {
                    direction: Vec3::Y,
                    strength: 1.0,
                });
            let set = |lighting: &mut Lighting, light: Light| -> AppCommand {
                match lighting.lights.first_mut() {
                    Some(l) => *l = light,
                    None => lighting.lights.push(light),
                }
                Command::SetLighting(lighting.clone()).into()
            };
            let (resp, dir) = light_gizmo(ui, light.direction, back);
            if let Some(direction) = dir {
                cmds.push(set(&mut lighting, Light { direction, ..light }));
            }
            if resp.drag_stopped() {
                cmds.push(Command::EndGesture.into());
            }
            let mut strength = light.strength;
            let (changed, ended) =
                labelled_slider(ui, "Strength", &mut strength, 0.0..=2.0, false);
            if changed {
                let light = lighting.lights.first().copied().unwrap_or(light);
                cmds.push(set(&mut lighting, Light { strength, ..light }));
            }
            if ended {
                cmds.push(Command::EndGesture.into());
            }
            ui.separator();
            let mut sigma = relight.sigma;
            let (changed, ended) =
                labelled_slider(ui, "Cutoff σ", &mut sigma, 1.0..=max_sigma, true);
            if changed {
                cmds.push(Command::SetSigma(sigma).into());
            }
            if ended {
                cmds.push(Command::EndGesture.into());
            }
            ui.horizontal(|ui| match estimating {
                Some((fraction, done, total)) => {
                    ui.add(
                        egui::ProgressBar::new(fraction)
                            .desired_width(120.0)
                            .text(format!("Estimating {done}/{total}")),
                    );
                    if ui.button("Cancel estimate").clicked() {
                        cmds.push(AppCommand::CancelEstimate);
                    }
                }
                None => {
                    if ui
                        .button("Estimate")
                        .on_hover_text(
                            "Estimate every material's k_d, i_s and ρ from this frame's layers (one undo step)",
                        )
                        .clicked()
                    {
                        cmds.push(AppCommand::Estimate);
                    }
                    let label = ui.label("frames");
                    ui.add(egui::DragValue::new(&mut frames).range(1..=16))
                        .labelled_by(label.id);
                }
            });
            for m in &mats {
                ui.separator();
                let stored = relight.materials.get(&m.id).copied();
                let mut p = stored.unwrap_or_default();
                let before = p;
                let mut ended = false;
                ui.horizontal(|ui| {
                    // k_d is stored in linear light; the picker shows sRGB.
                    let mut kd = p.kd.to_array();
                    if ui.color_edit_button_rgb(&mut kd).changed() {
                        p.kd = Vec3::from_array(kd);
                    }
                    // Names the picker (and is not the materials panel's
                    // label of the same material).
                    ui.label(format!("{} — k_d", m.name));
                    if stored.is_none() {
                        ui.weak("(not estimated)");
                    }
                });
                let (_, e) = labelled_slider(ui, "i_s", &mut p.is, 0.0..=1.0, false);
                ended |= e;
                let (_, e) = labelled_slider(ui, "ρ", &mut p.rho, 0.0..=2.0, false);
                ended |= e;
                if p != before {
                    cmds.push(Command::SetMaterialParams(m.id, p).into());
                }
                if ended {
                    cmds.push(Command::EndGesture.into());
                }
            }
        });
        if let Some(o) = &mut self.open {
            o.relight.estimate_frames = frames;
        }
        self.queue.extend(cmds);
    }
}

/// The light gizmo: a sphere seen from the 3D view's camera, the light's
/// direction a dot on it (filled on the hemisphere facing the viewer,
/// a ring behind). Dragging puts the light under the pointer, on the
/// front hemisphere. Returns the new direction while dragged.
fn light_gizmo(ui: &mut egui::Ui, dir: Vec3, back: Vec3) -> (egui::Response, Option<Vec3>) {
    let (rect, resp) = ui.allocate_exact_size(egui::Vec2::splat(GIZMO), Sense::drag());
    resp.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Slider, true, "Light direction"));
    let c = rect.center();
    let radius = GIZMO * 0.5 - 4.0;
    let painter = ui.painter_at(rect);
    painter.circle_filled(c, radius, Color32::from_gray(45));
    painter.circle_stroke(c, radius, Stroke::new(1.0, Color32::from_gray(110)));
    let (p, front) = gizmo_point(dir, back);
    let at = c + p * radius;
    if front {
        painter.circle_filled(at, 5.0, Color32::from_rgb(255, 210, 90));
    } else {
        painter.circle_stroke(at, 5.0, Stroke::new(1.5, Color32::from_rgb(255, 210, 90)));
    }
    let new = (resp.dragged() || resp.drag_started())
        .then(|| resp.interact_pointer_pos())
        .flatten()
        .map(|pos: Pos2| gizmo_direction((pos - c) / radius, back));
    (resp, new)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gizmo_centre_points_at_the_viewer_and_its_rim_sideways() {
        let back = Vec3::new(0.0, 0.0, 1.0);
        let d = gizmo_direction(egui::Vec2::ZERO, back);
        assert!((d - back).length() < 1e-6);
        // Right on screen is +x for a viewer on +z; up on screen is +y.
        let r = gizmo_direction(egui::vec2(1.0, 0.0), back);
        assert!((r - Vec3::X).length() < 1e-6, "{r}");
        let u = gizmo_direction(egui::vec2(0.0, -2.0), back);
        assert!((u - Vec3::Y).length() < 1e-6, "beyond the rim: on it, {u}");
        // Any point maps back to where it was dragged.
        let d = gizmo_direction(egui::vec2(0.3, 0.4), back);
        let (p, front) = gizmo_point(d, back);
        assert!(front && (p - egui::vec2(0.3, 0.4)).length() < 1e-5);
    }
}
