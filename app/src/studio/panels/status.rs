//! The status bar: background jobs with their progress and Cancel, the project, and the last message.

use crate::studio::{AppCommand, Command, StudioApp};

impl StudioApp {
    pub(in crate::studio) fn status_bar(&mut self, ui: &mut egui::Ui) {
        let mut cmds = Vec::new();
        ui.horizontal(|ui| {
            if let Some(o) = &self.open {
                if let Some(job) = &o.layers {
                    let p = job.progress();
                    ui.label("Building layers");
                    ui.add(
                        egui::ProgressBar::new(p.fraction())
                            .desired_width(160.0)
                            .text(format!("{}/{}", p.done(), p.total())),
                    );
                    if ui.button("Cancel").clicked() {
                        cmds.push(AppCommand::CancelLayers);
                    }
                }
                if !o.failed.is_empty() {
                    let n = o.failed.len();
                    ui.menu_button(
                        format!("{n} frame{} failed", if n == 1 { "" } else { "s" }),
                        |ui| {
                            for (f, e) in &o.failed {
                                if ui.button(format!("Frame {f}")).on_hover_text(e).clicked() {
                                    cmds.push(Command::SetFrame(*f).into());
                                    ui.close();
                                }
                            }
                        },
                    )
                    .response
                    .on_hover_text("Frames whose layers could not be built; click one to go there");
                }
                if !o.doc.damaged.is_empty() {
                    let n = o.doc.damaged.len();
                    ui.menu_button(
                        format!("{n} damaged frame{}", if n == 1 { "" } else { "s" }),
                        |ui| {
                            for (f, e) in &o.doc.damaged {
                                if ui.button(format!("Frame {f}")).on_hover_text(e).clicked() {
                                    cmds.push(Command::SetFrame(*f).into());
                                    ui.close();
                                }
                            }
                        },
                    )
                    .response
                    .on_hover_text(
                        "Frames whose saved labels could not be read; paint one to replace it",
                    );
                }
                if let Some(job) = o.relight.estimate_job() {
                    let p = job.progress();
                    ui.label("Estimating materials");
                    ui.add(
                        egui::ProgressBar::new(p.fraction())
                            .desired_width(120.0)
                            .text(format!("{}/{}", p.done(), p.total())),
                    );
                    if ui.button("Cancel").clicked() {
                        cmds.push(AppCommand::CancelEstimate);
                    }
                }
                if let Some((path, job)) = &self.export {
                    let p = job.progress();
                    ui.label(format!(
                        "Exporting {}",
                        path.file_name().map_or_else(
                            || path.display().to_string(),
                            |n| n.to_string_lossy().into_owned()
                        )
                    ));
                    ui.add(
                        egui::ProgressBar::new(p.fraction())
                            .desired_width(120.0)
                            .text(format!("{}/{}", p.done(), p.total())),
                    );
                    if ui.button("Cancel").clicked() {
                        cmds.push(AppCommand::CancelExport);
                    }
                }
                if let Some(note) = self.relight_note() {
                    ui.label(note);
                }
                if self.save.is_some() {
                    ui.spinner();
                    ui.label("Saving");
                }
                let dirty = if o.doc.is_dirty() {
                    " (unsaved changes)"
                } else {
                    ""
                };
                ui.label(format!("{}{dirty}", o.doc.project_dir.display()));
                if ui
                    .small_button("Clear layer cache")
                    .on_hover_text(format!(
                        "Delete the top layers kept in {}; they are built again when needed",
                        crate::studio::open::layer_cache(&o.doc.project_dir).display()
                    ))
                    .clicked()
                {
                    cmds.push(AppCommand::ClearLayerCache);
                }
            }
            if let Some(m) = self.message.clone() {
                ui.separator();
                ui.label(m);
                if ui.small_button("Dismiss").clicked() {
                    self.message = None;
                }
            }
        });
        self.queue.extend(cmds);
    }
}
