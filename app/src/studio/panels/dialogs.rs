//! Modal dialogs: restoring autosaved work and saving before closing.

use fvv_core::project::{self, Slot};

use crate::studio::{AppCommand, StudioApp};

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

impl StudioApp {
    pub(in crate::studio) fn dialogs(&mut self, ctx: &egui::Context) {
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
                self.push(AppCommand::RestoreRecovery);
            } else if discard {
                self.push(AppCommand::DiscardRecovery);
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
                // The window closes once the save has succeeded.
                self.push(AppCommand::Save);
                self.close_after_save = true;
                self.confirm_close = false;
            } else if close {
                if let Some(o) = &mut self.open {
                    // Keep the work recoverable: write the recovery copy
                    // now, on this thread, as the window is going away.
                    let _ = project::save(&o.doc.project_dir, &o.doc.data, Slot::Recovery);
                    let rev = o.doc.revision();
                    o.doc.mark_saved(rev);
                }
                self.confirm_close = false;
                ctx.send_viewport_cmd(egui::ViewportCommand::Close);
            } else if cancel {
                self.confirm_close = false;
            }
        }
    }
}
