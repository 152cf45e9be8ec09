//! The toolbar: file and undo buttons, tools and their settings, and the keyboard shortcuts.

use egui::{Key, KeyboardShortcut, Modifiers};

use fvv_core::project::Settings;

use crate::studio::jobs::ExportKind;
use crate::studio::{AppCommand, Command, StudioApp, Tool};

impl StudioApp {
    pub(in crate::studio) fn shortcuts(&mut self, ui: &mut egui::Ui) {
        // While a text field has the keyboard, its keys are its own: Ctrl+Z
        // undoes typing there, not a stroke. Only Ctrl+S still saves.
        let typing = ui.ctx().egui_wants_keyboard_input();
        let (open, save_as) = ui.input_mut(|i| {
            (
                i.consume_shortcut(&KeyboardShortcut::new(Modifiers::COMMAND, Key::O)),
                i.consume_shortcut(&KeyboardShortcut::new(
                    Modifiers::COMMAND | Modifiers::SHIFT,
                    Key::S,
                )),
            )
        });
        if open {
            self.push(AppCommand::OpenDialog);
        }
        if save_as {
            self.push(AppCommand::SaveAsDialog);
        }
        let export = ui
            .input_mut(|i| i.consume_shortcut(&KeyboardShortcut::new(Modifiers::COMMAND, Key::E)));
        if export && self.open.is_some() && !self.exporting() {
            self.push(AppCommand::ExportDialog);
        }
        let (undo, redo, redo_y, save, grow, shrink, esc, enter) = ui.input_mut(|i| {
            let save = i.consume_shortcut(&KeyboardShortcut::new(Modifiers::COMMAND, Key::S));
            if typing {
                return (false, false, false, save, false, false, false, false);
            }
            // Ctrl+Shift+Z before Ctrl+Z: the plain shortcut would also match it.
            let redo = i.consume_shortcut(&KeyboardShortcut::new(
                Modifiers::COMMAND | Modifiers::SHIFT,
                Key::Z,
            ));
            (
                i.consume_shortcut(&KeyboardShortcut::new(Modifiers::COMMAND, Key::Z)),
                redo,
                i.consume_shortcut(&KeyboardShortcut::new(Modifiers::COMMAND, Key::Y)),
                save,
                i.key_pressed(Key::CloseBracket),
                i.key_pressed(Key::OpenBracket),
                i.key_pressed(Key::Escape),
                i.key_pressed(Key::Enter),
            )
        });
        if undo {
            self.push(Command::Undo);
        }
        if redo || redo_y {
            self.push(Command::Redo);
        }
        if save {
            self.push(AppCommand::Save);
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

    pub(in crate::studio) fn top_bar(&mut self, ui: &mut egui::Ui) {
        ui.horizontal_wrapped(|ui| {
            let has_doc = self.open.is_some();
            if ui
                .button("Open…")
                .on_hover_text("Open a scene or project folder (Ctrl+O)")
                .clicked()
            {
                self.push(AppCommand::OpenDialog);
            }
            if ui
                .add_enabled(has_doc, egui::Button::new("Save as…"))
                .on_hover_text("Save the project into a new folder (Ctrl+Shift+S)")
                .clicked()
            {
                self.push(AppCommand::SaveAsDialog);
            }
            if ui
                .add_enabled(has_doc, egui::Button::new("Save"))
                .on_hover_text("Ctrl+S")
                .clicked()
            {
                self.push(AppCommand::Save);
            }
            egui::ComboBox::from_id_salt("export_kind")
                .width(80.0)
                .selected_text(match self.export_kind {
                    ExportKind::Layered => "Layered",
                    ExportKind::Relit => "Relit",
                    ExportKind::Both => "Both",
                })
                .show_ui(ui, |ui| {
                    for (k, name) in [
                        (ExportKind::Layered, "Layered"),
                        (ExportKind::Relit, "Relit"),
                        (ExportKind::Both, "Both"),
                    ] {
                        ui.selectable_value(&mut self.export_kind, k, name);
                    }
                })
                .response
                .on_hover_text("What the package holds: the view-dependent layers, the relit materials (labels on every frame, the tuned k_d, i_s, ρ and lights), or both");
            if ui
                .add_enabled(has_doc && !self.exporting(), egui::Button::new("Export…"))
                .on_hover_text("Write a package for the player at the project's UV size (Ctrl+E)")
                .clicked()
            {
                self.push(AppCommand::ExportDialog);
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
            let doubt = ui
                .checkbox(&mut self.show_doubt, "Uncertainty")
                .on_hover_text("Tint texels propagation was unsure of (magenta: even odds)");
            if doubt.changed()
                && let Some(o) = &mut self.open
            {
                o.overlay_frame = None;
            }
        });
        ui.horizontal_wrapped(|ui| {
            ui.spacing_mut().slider_width = 110.0;
            // Each value box keeps one width whatever it shows, so nothing
            // moves as values change; each label stands before its slider.
            ui.spacing_mut().interact_size.x = 52.0;
            if let Some(o) = &self.open {
                let mut s: Settings = o.doc.data.settings.clone();
                let before = s.clone();
                let sliders: [(&str, &mut f32, std::ops::RangeInclusive<f32>, bool); 5] = [
                    ("Radius", &mut s.brush_radius, 0.5..=256.0, true),
                    ("Hardness", &mut s.brush_hardness, 0.0..=1.0, false),
                    ("Fill tolerance", &mut s.fill_tolerance, 0.0..=1.0, false),
                    ("Snap tolerance", &mut s.snap_tolerance, 0.0..=1.0, false),
                    ("Opacity", &mut s.overlay_opacity, 0.0..=1.0, false),
                ];
                for (name, value, range, log) in sliders {
                    ui.group(|ui| {
                        let label = ui.label(name);
                        ui.add(
                            egui::Slider::new(value, range)
                                .logarithmic(log)
                                .fixed_decimals(if log { 1 } else { 2 }),
                        )
                        .labelled_by(label.id);
                    });
                }
                if s != before {
                    self.push(Command::Settings(s));
                }
            }
        });
    }
}
