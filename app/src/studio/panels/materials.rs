//! The materials panel: add, rename, recolour, reorder, hide, lock and delete materials.

use crate::studio::{AppCommand, Command, StudioApp};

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

impl StudioApp {
    pub(in crate::studio) fn materials_panel(&mut self, ui: &mut egui::Ui) {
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
        self.queue.extend(cmds.into_iter().map(AppCommand::from));
    }
}
