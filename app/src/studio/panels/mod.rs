//! The studio's panels, one file each. Panels read the app's state and
//! push [`crate::studio::AppCommand`]s; they change nothing themselves
//! apart from their own view state (zoom, orbit, the tool, text being
//! edited).

pub mod canvas;
mod dialogs;
mod materials;
mod relight;
mod status;
mod timeline;
mod toolbar;
mod view;

use egui::Pos2;

use super::StudioApp;

impl StudioApp {
    /// Lays out every panel for this frame.
    pub(in crate::studio) fn panels(&mut self, ui: &mut egui::Ui) {
        egui::Panel::top("toolbar").show(ui, |ui| self.top_bar(ui));
        egui::Panel::bottom("status").show(ui, |ui| self.status_bar(ui));
        egui::Panel::bottom("timeline").show(ui, |ui| self.timeline(ui));
        egui::Panel::left("materials")
            .exact_size(240.0)
            .show(ui, |ui| self.materials_panel(ui));
        egui::Panel::right("relight")
            .exact_size(250.0)
            .show(ui, |ui| self.relight_panel(ui));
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
    }
}
