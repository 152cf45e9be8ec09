//! What panels ask for, and the one place it is carried out: document
//! edits go to [`Document::apply`] (with undo), app actions start or stop
//! jobs. Also where the jobs' reports are taken in each frame.

use std::time::Instant;

use fvv_core::project::{self, Slot};

use super::jobs::{self, LayerMsg, Saved};
use super::{AUTOSAVE_EVERY, Command, Document, StudioApp};

/// A request from a panel, a shortcut or a test.
#[derive(Debug, Clone, PartialEq)]
pub enum AppCommand {
    /// An edit of the document (undoable).
    Doc(Command),
    /// Save the project (on a worker thread).
    Save,
    /// Start a propagation run over every frame (`None`) or from a frame on.
    Propagate(Option<usize>),
    /// Stop the propagation run; the document stays as it is.
    CancelPropagation,
    /// Stop building top layers.
    CancelLayers,
    /// Replace the document by the autosaved work.
    RestoreRecovery,
    /// Delete the autosaved work.
    DiscardRecovery,
    /// Delete the project's layer cache (top layers are built again).
    ClearLayerCache,
    /// Open the project whose scene moved on the scene at this folder.
    Relocate(std::path::PathBuf),
    /// Show the folder dialog to open a scene or project.
    OpenDialog,
    /// Open a scene or project folder (what the dialog answers).
    Open(std::path::PathBuf),
    /// Show the folder dialog to save the project elsewhere.
    SaveAsDialog,
    /// Make this folder the project's and save there (the old one stays).
    SaveAs(std::path::PathBuf),
    /// Estimate the materials from the shown frame's layers (a job; the
    /// result lands as one undo step).
    Estimate,
    /// Stop the estimate; the document stays as it is.
    CancelEstimate,
    /// Show the file dialog to export a package.
    ExportDialog,
    /// Export the sequence as a layered package to this file (a job; the
    /// file appears only when complete).
    Export(std::path::PathBuf),
    /// Stop the export; nothing is left at the package's path.
    CancelExport,
}

impl From<Command> for AppCommand {
    fn from(c: Command) -> Self {
        Self::Doc(c)
    }
}

impl StudioApp {
    /// Carries out every queued command, in order.
    pub(super) fn apply_queue(&mut self) {
        for cmd in std::mem::take(&mut self.queue) {
            self.apply(cmd);
        }
    }

    /// Carries out one command.
    pub(super) fn apply(&mut self, cmd: AppCommand) {
        match cmd {
            AppCommand::Doc(c) => self.apply_doc(c),
            AppCommand::Save => self.start_save(),
            AppCommand::Propagate(from) => self.start_propagation(from),
            AppCommand::CancelPropagation => {
                if let Some(run) = self.open.as_mut().and_then(|o| o.propagation.as_mut()) {
                    run.cancelled = true;
                    run.job.cancel();
                }
            }
            AppCommand::CancelLayers => {
                if let Some(job) = self.open.as_ref().and_then(|o| o.layers.as_ref()) {
                    job.cancel();
                }
            }
            AppCommand::RestoreRecovery => {
                self.recovery = None;
                self.restore_recovery();
            }
            AppCommand::ClearLayerCache => self.clear_layer_cache(),
            AppCommand::OpenDialog => self.start_dialog(jobs::Pick::Open),
            AppCommand::SaveAsDialog => self.start_dialog(jobs::Pick::SaveAs),
            AppCommand::Open(path) => self.open_other(&path),
            AppCommand::Estimate => self.start_estimate(false),
            AppCommand::CancelEstimate => self.cancel_estimate(),
            AppCommand::ExportDialog => self.start_dialog(jobs::Pick::Export),
            AppCommand::Export(path) => self.start_export(path),
            AppCommand::CancelExport => {
                if let Some((_, job)) = &self.export {
                    job.cancel();
                }
            }
            AppCommand::SaveAs(dir) => self.save_as(dir),
            AppCommand::Relocate(scene) => {
                if let Some((project, _)) = self.relocate.clone() {
                    self.open_with_scene(&project, &scene);
                }
            }
            AppCommand::DiscardRecovery => {
                self.recovery = None;
                if let Some(o) = &self.open
                    && let Err(e) = project::discard_recovery(&o.doc.project_dir)
                {
                    self.message = Some(e.to_string());
                }
            }
        }
    }

    fn apply_doc(&mut self, cmd: Command) {
        let Some(o) = &mut self.open else {
            return;
        };
        let frame = o.doc.data.view.frame;
        let guide = o.tops.get(frame).and_then(Option::as_ref).cloned();
        let revision = o.doc.revision();
        match o.doc.apply(cmd, guide.as_deref()) {
            Ok(ch) => {
                if ch.all || ch.frame {
                    o.overlay_frame = None;
                }
                // Edited labels are no longer what propagation doubted.
                if (ch.all && !o.doubt.is_empty())
                    || o.doubt.contains_key(&frame) && !ch.texels.is_empty()
                {
                    if ch.all {
                        o.doubt.clear();
                    } else {
                        o.doubt.remove(&frame);
                    }
                    o.overlay_frame = None;
                }
                o.dirty = o.dirty.union(ch.texels);
                if ch.notice.is_some() {
                    self.message = ch.notice;
                } else if o.doc.revision() != revision {
                    // An edit makes the last message stale: a refusal it
                    // answered, or a "Saved" it has outdated.
                    self.message = None;
                }
            }
            Err(e) => self.message = Some(e),
        }
    }

    fn start_dialog(&mut self, pick: jobs::Pick) {
        if self.dialog.is_some() {
            return;
        }
        // Beside the open project, else where the studio was started.
        let start = self
            .open
            .as_ref()
            .and_then(|o| o.doc.project_dir.parent().map(std::path::Path::to_path_buf))
            .or_else(|| std::env::current_dir().ok());
        match jobs::pick_folder(pick, start, self.wake.clone()) {
            Ok(job) => self.dialog = Some((pick, job)),
            Err(e) => self.message = Some(format!("Could not show the folder dialog: {e}")),
        }
    }

    /// Starts exporting the open sequence at `path`, in the modes chosen
    /// beside *Export…*, at the project's UV size: layered with the
    /// exporter's defaults (λ 4, ASTC 8x8, zlib), relit with the project's
    /// labels, tuned materials, cutoff and lights.
    fn start_export(&mut self, path: std::path::PathBuf) {
        let Some(o) = &self.open else {
            return;
        };
        if self.export.is_some() {
            self.message = Some("An export is running; wait for it or cancel it.".into());
            return;
        }
        let path = if path.extension().is_none() {
            path.with_extension("fvvpkg")
        } else {
            path
        };
        let layered = super::played::layered_params(&o.doc.data);
        let uv_size = layered.uv_size;
        let relit = fvv_export::RelitParams::from_project(&o.doc.data, uv_size);
        match jobs::export(
            o.seq.clone(),
            path.clone(),
            self.export_kind,
            layered,
            relit,
            self.wake.clone(),
        ) {
            Ok(job) => {
                self.message = Some(format!("Exporting {}…", path.display()));
                self.export = Some((path, job));
            }
            Err(e) => self.message = Some(format!("Could not start the export: {e}")),
        }
    }

    /// Opens another scene or project; unsaved work of the open one is
    /// written to its recovery file first, so nothing is lost.
    fn open_other(&mut self, path: &std::path::Path) {
        if self.save.is_some() || self.autosave.is_some() {
            self.message =
                Some("A save is still being written; open again when it is done.".into());
            return;
        }
        if let Some(o) = &self.open
            && o.doc.is_dirty()
            && let Err(e) = project::save(&o.doc.project_dir, &o.doc.data, Slot::Recovery)
        {
            self.message = Some(format!(
                "Not opened: the unsaved changes could not be kept in the recovery file ({e})"
            ));
            return;
        }
        // Jobs of the old project end with it.
        self.open = None;
        self.open_path(path);
    }

    /// Makes `dir` the project folder and saves there.
    fn save_as(&mut self, dir: std::path::PathBuf) {
        let Some(o) = &mut self.open else {
            return;
        };
        if dir.join("project.json").exists() || dir.join("scene.json").exists() {
            self.message = Some(format!(
                "{} already holds a project or a scene: choose a new or empty folder",
                dir.display()
            ));
            return;
        }
        if self.save.is_some() {
            self.message = Some("A save is still being written; try again when it is done.".into());
            return;
        }
        let scene_root = o.seq.scene().root.clone();
        o.doc.data.scene = project::relative_scene_path(&dir, &scene_root);
        o.doc.project_dir = dir;
        o.doc.force_dirty();
        self.start_save();
    }

    fn clear_layer_cache(&mut self) {
        let Some(o) = &self.open else {
            return;
        };
        if o.layers.is_some() || o.propagation.is_some() {
            self.message =
                Some("The layer cache is in use: wait for the layers or the propagation to finish, or cancel them.".into());
            return;
        }
        let dir = super::open::layer_cache(&o.doc.project_dir);
        self.message = Some(match o.seq.clear_cache() {
            Ok(()) => format!(
                "Cleared the layer cache ({}); layers the studio has shown stay until it is reopened.",
                dir.display()
            ),
            Err(e) => format!("Could not clear the layer cache {}: {e}", dir.display()),
        });
    }

    /// Starts writing a snapshot of the document; one asked for while a
    /// save runs follows it.
    fn start_save(&mut self) {
        let Some(o) = &mut self.open else {
            return;
        };
        if self.save.is_some() {
            self.save_again = true;
            return;
        }
        o.doc.data.view.zoom = self.canvas.zoom;
        o.doc.data.view.pan = self.canvas.pan.to_array();
        o.doc.data.view.orbit_yaw = self.orbit.yaw;
        o.doc.data.view.orbit_pitch = self.orbit.pitch;
        o.doc.data.view.orbit_distance = self.orbit.distance;
        // Label maps are shared: the snapshot copies no texels.
        match jobs::save(
            o.doc.project_dir.clone(),
            o.doc.data.clone(),
            Slot::Main,
            o.doc.revision(),
            self.wake.clone(),
        ) {
            Ok(job) => {
                self.save = Some(job);
                self.message = Some("Saving…".into());
            }
            Err(e) => self.message = Some(format!("Could not start saving: {e}")),
        }
    }

    /// Takes what the layer and save jobs reported; starts an autosave when due.
    pub(super) fn poll_jobs(&mut self) {
        if let Some((pick, job)) = &self.dialog {
            let (answers, ended) = job.poll();
            let pick = *pick;
            if ended {
                self.dialog = None;
            }
            for picked in answers.into_iter().flatten() {
                self.queue.push(match pick {
                    jobs::Pick::Open => AppCommand::Open(picked),
                    jobs::Pick::SaveAs => AppCommand::SaveAs(picked),
                    jobs::Pick::Export => AppCommand::Export(picked),
                });
            }
        }
        if let Some((path, job)) = &self.export {
            let (msgs, ended) = job.poll();
            for result in msgs {
                self.message = Some(match result {
                    Ok(Some(r)) => format!(
                        "Exported {}: {} frames, {:.1} MB ({:.1} MB per 10 s)",
                        r.path.display(),
                        r.frames,
                        r.bytes as f64 / 1e6,
                        r.bytes_per_10s / 1e6
                    ),
                    Ok(None) => format!(
                        "Export cancelled; nothing was written at {}",
                        path.display()
                    ),
                    Err(e) => format!("Export failed, nothing was written: {e}"),
                });
            }
            if ended {
                self.export = None;
            }
        }
        let Some(o) = &mut self.open else {
            return;
        };
        if let Some(job) = &o.layers {
            let (msgs, ended) = job.poll();
            for msg in msgs {
                match msg {
                    LayerMsg::Frame(f, img) => {
                        if f == o.doc.data.view.frame {
                            o.overlay_frame = None;
                        }
                        if let Some(slot) = o.tops.get_mut(f) {
                            *slot = Some(img);
                        }
                    }
                    LayerMsg::Failed(f, e) => {
                        self.message =
                            Some(format!("Building the layers of frame {f} failed: {e}"));
                        o.failed.push((f, e));
                    }
                }
            }
            if ended {
                o.layers = None;
            }
        }
        for (job, is_main) in [(&mut self.save, true), (&mut self.autosave, false)] {
            let Some(j) = job else { continue };
            let (msgs, ended) = j.poll();
            for Saved {
                slot,
                revision,
                result,
            } in msgs
            {
                match (slot, result) {
                    (Slot::Main, Ok(())) => {
                        o.doc.mark_saved(revision);
                        self.message = Some(format!("Saved {}", o.doc.project_dir.display()));
                    }
                    (Slot::Recovery, Ok(())) => o.doc.mark_autosaved(revision),
                    (Slot::Main, Err(e)) => {
                        self.close_after_save = false;
                        self.message = Some(format!("Save failed, nothing was overwritten: {e}"));
                    }
                    (Slot::Recovery, Err(e)) => {
                        self.message = Some(format!("Autosave failed: {e}"));
                    }
                }
            }
            if ended {
                *job = None;
                if is_main && std::mem::take(&mut self.save_again) {
                    self.queue.push(AppCommand::Save);
                }
            }
        }
        if self.autosave.is_none()
            && self.save.is_none()
            && o.doc.needs_autosave()
            && self.last_autosave.elapsed() >= AUTOSAVE_EVERY
            && !o.doc.stroking()
        {
            self.last_autosave = Instant::now();
            self.autosave = start_autosave(&o.doc, self.wake.clone())
                .map_err(|e| self.message = Some(format!("Autosave failed: {e}")))
                .ok();
        }
    }
}

fn start_autosave(doc: &Document, wake: jobs::Wake) -> std::io::Result<jobs::Job<Saved>> {
    jobs::save(
        doc.project_dir.clone(),
        doc.data.clone(),
        Slot::Recovery,
        doc.revision(),
        wake,
    )
}
