//! Long work of the studio on named worker threads, all through one
//! [`Job`] type: building the top layers, propagating labels, saving and
//! autosaving. A job reports progress through a shared core
//! [`Progress`], can be cancelled, hands results back over a channel that
//! the UI drains once per frame, wakes the UI whenever it has something to
//! show, and is joined when dropped, so the UI never blocks on it and no
//! thread outlives its result.

use std::collections::{BTreeMap, VecDeque};
use std::ops::Range;
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;

use image::RgbaImage;

use fvv_core::flow::Preset;
use fvv_core::labels::LabelMap;
use fvv_core::metrics::label_scores;
use fvv_core::paint::{Rect, compose_overlay};
use fvv_core::progress::Progress;
use fvv_core::project::{ProjectData, Slot};
use fvv_core::propagate::{
    FrameResult, PropagateError, PropagateParams, PropagateRequest, propagate,
};
use fvv_core::sequence::{Sequence, SequenceError, TopLayers, UvGrid};

/// Asks the UI for a new frame (egui's `request_repaint`); a no-op without one.
pub type Wake = Arc<dyn Fn() + Send + Sync>;

/// A wake that does nothing (tests without a UI).
#[must_use]
pub fn no_wake() -> Wake {
    Arc::new(|| {})
}

/// Where a job's messages go: each one sent wakes the UI.
pub struct Outbox<M> {
    tx: Sender<M>,
    wake: Wake,
}

impl<M> Outbox<M> {
    /// Sends `m`; false when nobody listens any more (the job was dropped).
    pub fn send(&self, m: M) -> bool {
        let ok = self.tx.send(m).is_ok();
        (self.wake)();
        ok
    }
}

/// One background job on a named thread.
pub struct Job<M> {
    progress: Arc<Progress>,
    rx: Receiver<M>,
    handle: Option<JoinHandle<()>>,
}

impl<M: Send + 'static> Job<M> {
    /// Runs `work` on a thread called `name`. `work` counts its steps and
    /// checks for cancellation on the [`Progress`] it is given, and sends
    /// results through the [`Outbox`]; every step and message wakes the UI.
    pub fn start(
        name: &str,
        wake: Wake,
        work: impl FnOnce(&Progress, &Outbox<M>) + Send + 'static,
    ) -> std::io::Result<Self> {
        let w = wake.clone();
        let progress = Arc::new(Progress::with_listener(move |_, _| w()));
        let (tx, rx) = channel();
        let p = progress.clone();
        let handle = std::thread::Builder::new()
            .name(name.to_string())
            .spawn(move || {
                let outbox = Outbox { tx, wake };
                work(&p, &outbox);
                // The last wake: the UI sees the job finished even when it
                // sent nothing.
                (outbox.wake)();
            })?;
        Ok(Self {
            progress,
            rx,
            handle: Some(handle),
        })
    }
}

impl<M> Job<M> {
    /// Steps done and in all.
    #[must_use]
    pub fn progress(&self) -> &Progress {
        &self.progress
    }

    /// Asks the job to stop at its next check.
    pub fn cancel(&self) {
        self.progress.cancel();
    }

    /// The messages since the last call, and whether the job has ended
    /// (then these are its last).
    pub fn poll(&self) -> (Vec<M>, bool) {
        // Checked before draining: a job that ended sent everything first.
        let ended = self.handle.as_ref().is_none_or(JoinHandle::is_finished);
        (self.rx.try_iter().collect(), ended)
    }
}

impl<M> Drop for Job<M> {
    fn drop(&mut self) {
        // Jobs check for cancellation between steps, so this waits one step at most.
        self.cancel();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// A message of the layer job.
pub enum LayerMsg {
    /// The top layer of a frame.
    Frame(usize, Arc<RgbaImage>),
    /// A frame's layer could not be built; the others go on.
    Failed(usize, String),
}

/// Builds (or loads from the sequence's cache) the top layer of every
/// frame at `uv_size`², `first` frame first.
pub fn layers(
    seq: Arc<Sequence>,
    uv_size: u32,
    first: usize,
    wake: Wake,
) -> std::io::Result<Job<LayerMsg>> {
    Job::start("fvv-layers", wake, move |progress, out| {
        let n = seq.frames();
        progress.start(n);
        let first = first.min(n.saturating_sub(1));
        for f in (first..n).chain(0..first) {
            if progress.is_cancelled() {
                break;
            }
            let msg = match seq.top_layer_at(f, uv_size) {
                Ok(top) => LayerMsg::Frame(f, Arc::new(top)),
                Err(e) => LayerMsg::Failed(f, e.to_string()),
            };
            progress.advance();
            if !out.send(msg) {
                break;
            }
        }
    })
}

/// Longest side of the live preview of a propagation run, pixels.
pub const PREVIEW_SIZE: u32 = 160;

/// What a propagation run starts from: a snapshot of the document, so the
/// artist can go on working while it runs.
pub struct PropagationInput {
    /// The sequence.
    pub seq: Arc<Sequence>,
    /// Side of the label maps.
    pub uv_size: u32,
    /// The frames to produce.
    pub range: Range<usize>,
    /// Keyframe labels (frame → labels).
    pub keyframes: Arc<BTreeMap<usize, LabelMap>>,
    /// Speed against accuracy.
    pub preset: Preset,
    /// Top layers the studio has already built (index = frame); the job
    /// asks the sequence for the rest.
    pub tops: Vec<Option<Arc<RgbaImage>>>,
    /// Material colours and visibility of the preview.
    pub palette: ([[u8; 3]; 256], [bool; 256]),
    /// Overlay opacity of the preview.
    pub opacity: f32,
}

/// One frame finished by a propagation run.
pub struct PropagatedMsg {
    /// The frame.
    pub frame: usize,
    /// The mIoU propagation expects of it from its per-texel posteriors,
    /// 0..=1 (1 on keyframes): the same scale as `iou`.
    pub confidence: f32,
    /// mIoU against the scene's ground truth, when it has one and its
    /// material ids are the labels' (see `mismatch`).
    pub iou: Option<f32>,
    /// The ground truth's material ids and the labels', when no id of the
    /// labels is in the truth: then an IoU would only say the numbering
    /// differs, and none is given.
    pub mismatch: Option<(Vec<u8>, Vec<u8>)>,
    /// The frame's top layer with the new labels over it, at most
    /// [`PREVIEW_SIZE`] on a side.
    pub preview: RgbaImage,
}

/// How a propagation run ended.
pub enum PropagateOutcome {
    /// The results of the range, in order.
    Done(Vec<FrameResult>),
    /// Stopped by the artist.
    Cancelled,
    /// Failed; the text says why.
    Failed(String),
}

/// A message of the propagation job.
pub enum PropagateMsg {
    /// A frame is final.
    Frame(PropagatedMsg),
    /// The run ended (always the last message).
    Finished(PropagateOutcome),
}

/// The studio's top layers: those already built, else the sequence's;
/// the last few handed out are kept for the previews.
struct StudioTops<'a> {
    input: &'a PropagationInput,
    recent: Mutex<VecDeque<(usize, Arc<RgbaImage>)>>,
}

impl TopLayers for StudioTops<'_> {
    fn frames(&self) -> usize {
        self.input.seq.frames()
    }

    fn top_layer(&self, frame: usize, grid: &UvGrid) -> Result<RgbaImage, SequenceError> {
        let img = match self.input.tops.get(frame).cloned().flatten() {
            Some(t) => t,
            None => Arc::new(self.input.seq.top_layer(frame, grid)?),
        };
        let mut r = self.recent.lock().unwrap_or_else(PoisonError::into_inner);
        r.push_back((frame, img.clone()));
        if r.len() > 3 {
            r.pop_front();
        }
        Ok((*img).clone())
    }
}

impl StudioTops<'_> {
    /// Frame `f`'s top layer if it was handed out lately or built before.
    fn guide(&self, f: usize) -> Option<Arc<RgbaImage>> {
        let r = self.recent.lock().unwrap_or_else(PoisonError::into_inner);
        r.iter()
            .rev()
            .find(|(g, _)| *g == f)
            .map(|(_, t)| t.clone())
            .or_else(|| self.input.tops.get(f).cloned().flatten())
    }
}

/// Propagates `input.keyframes` over `input.range`, sending a preview of
/// every finished frame.
pub fn propagation(input: PropagationInput, wake: Wake) -> std::io::Result<Job<PropagateMsg>> {
    Job::start("fvv-propagate", wake, move |progress, out| {
        let outcome = match run_propagation(&input, progress, out) {
            Ok(results) => PropagateOutcome::Done(results),
            Err(PropagateError::Cancelled) => PropagateOutcome::Cancelled,
            Err(e) => PropagateOutcome::Failed(e.to_string()),
        };
        out.send(PropagateMsg::Finished(outcome));
    })
}

fn run_propagation(
    input: &PropagationInput,
    progress: &Progress,
    out: &Outbox<PropagateMsg>,
) -> Result<Vec<FrameResult>, PropagateError> {
    let size = input.uv_size;
    let grid = input
        .seq
        .grid(size, size)
        .map_err(|source| PropagateError::Frame {
            frame: input.range.start,
            source: Box::new(source),
        })?;
    let tops = StudioTops {
        input,
        recent: Mutex::new(VecDeque::new()),
    };
    let on_frame = |f: usize, r: &FrameResult| {
        let guide = tops.guide(f);
        let (iou, mismatch) = match truth_iou(&input.seq, f, &r.labels) {
            Some(Truth::Score(v)) => (Some(v), None),
            Some(Truth::Mismatch(t, l)) => (None, Some((t, l))),
            None => (None, None),
        };
        out.send(PropagateMsg::Frame(PropagatedMsg {
            frame: f,
            confidence: r.expected_miou,
            iou,
            mismatch,
            preview: preview(guide.as_deref(), &r.labels, &input.palette, input.opacity),
        }));
    };
    propagate(
        &PropagateRequest {
            sequence: &tops,
            grid: &grid,
            range: input.range.clone(),
            keyframes: &input.keyframes,
            params: &PropagateParams::preset(input.preset),
            on_frame: Some(&on_frame),
        },
        progress,
    )
}

/// How a frame's labels compare with the scene's ground truth.
enum Truth {
    /// mIoU over the truth's materials.
    Score(f32),
    /// No material id of the labels occurs in the truth: the truth's ids
    /// and the labels', ascending, 0 left out.
    Mismatch(Vec<u8>, Vec<u8>),
}

/// `labels` against the scene's ground truth for frame `f`, when the scene
/// has one (brought to the labels' size by nearest sampling, which keeps
/// ids intact).
fn truth_iou(seq: &Sequence, f: usize, labels: &LabelMap) -> Option<Truth> {
    let truth = seq.scene().load_labels(f).ok()??;
    let truth = truth.resampled_nearest(labels.width, labels.height);
    let ids = |m: &LabelMap| {
        let mut seen = [false; 256];
        for &v in &m.ids {
            seen[v as usize] = true;
        }
        (1..=255u8)
            .filter(|&i| seen[i as usize])
            .collect::<Vec<u8>>()
    };
    let (t, l) = (ids(&truth), ids(labels));
    if !l.is_empty() && !l.iter().any(|i| t.contains(i)) {
        return Some(Truth::Mismatch(t, l));
    }
    label_scores(labels, &truth, 2)
        .ok()
        .map(|s| Truth::Score(s.miou as f32))
}

/// The overlay of `labels` on `guide` (blank when None), shrunk to at
/// most [`PREVIEW_SIZE`] on a side.
fn preview(
    guide: Option<&RgbaImage>,
    labels: &LabelMap,
    palette: &([[u8; 3]; 256], [bool; 256]),
    opacity: f32,
) -> RgbaImage {
    let (w, h) = (labels.width, labels.height);
    if w == 0 || h == 0 {
        return RgbaImage::new(1, 1);
    }
    let blank;
    let guide = match guide {
        Some(g) if g.dimensions() == (w, h) => g,
        _ => {
            blank = RgbaImage::new(w, h);
            &blank
        }
    };
    let mut full = RgbaImage::new(w, h);
    if compose_overlay(
        &mut full,
        guide,
        labels,
        &palette.0,
        &palette.1,
        opacity.clamp(0.0, 1.0),
        Rect::full(w, h),
    )
    .is_err()
    {
        return RgbaImage::new(1, 1);
    }
    let s = (w.max(h).max(1) as f32 / PREVIEW_SIZE as f32).max(1.0);
    let (tw, th) = (
        ((w as f32 / s) as u32).max(1),
        ((h as f32 / s) as u32).max(1),
    );
    RgbaImage::from_fn(tw, th, |x, y| {
        let sx = ((x as f32 + 0.5) * s) as u32;
        let sy = ((y as f32 + 0.5) * s) as u32;
        *full.get_pixel(sx.min(w - 1), sy.min(h - 1))
    })
}

/// How a save ended.
pub struct Saved {
    /// Which save.
    pub slot: Slot,
    /// The document revision it holds.
    pub revision: u64,
    /// Nothing was overwritten on failure; the text says why.
    pub result: Result<(), String>,
}

/// Writes `data` (a snapshot of the document at `revision`) to the
/// project folder's `slot`.
pub fn save(
    dir: PathBuf,
    data: ProjectData,
    slot: Slot,
    revision: u64,
    wake: Wake,
) -> std::io::Result<Job<Saved>> {
    let name = match slot {
        Slot::Main => "fvv-save",
        Slot::Recovery => "fvv-autosave",
    };
    Job::start(name, wake, move |_, out| {
        let result = fvv_core::project::save(&dir, &data, slot).map_err(|e| e.to_string());
        out.send(Saved {
            slot,
            revision,
            result,
        });
    })
}

/// What a file dialog was opened for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pick {
    /// A scene or project folder to open.
    Open,
    /// A new project folder to save into.
    SaveAs,
    /// A package file to export to.
    Export,
}

/// Shows the system's folder dialog on its own thread (it blocks until the
/// artist answers); the folder picked, or `None` when cancelled.
pub fn pick_folder(
    pick: Pick,
    start: Option<PathBuf>,
    wake: Wake,
) -> std::io::Result<Job<Option<PathBuf>>> {
    Job::start("fvv-dialog", wake, move |_, out| {
        let mut dialog = rfd::FileDialog::new().set_title(match pick {
            Pick::Open => "Open a scene or project folder",
            Pick::SaveAs => "Save the project as (a new folder)",
            Pick::Export => "Export a package for the player",
        });
        if let Some(dir) = start {
            dialog = dialog.set_directory(dir);
        }
        out.send(match pick {
            Pick::Export => dialog
                .add_filter("fvv package", &["fvvpkg"])
                .set_file_name("take.fvvpkg")
                .save_file(),
            _ => dialog.pick_folder(),
        });
    })
}

/// What an export job hands back: the report, None when cancelled, or why
/// it failed.
pub type Exported = Result<Option<fvv_export::ExportReport>, String>;

/// Which modes a studio export writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExportKind {
    /// The λ layers (Eq. 1).
    #[default]
    Layered,
    /// Material and detail maps with the tuned materials (Eq. 2).
    Relit,
    /// Both in one package.
    Both,
}

/// Exports `seq` as a package of `kind` at `path`; progress per frame,
/// cancellable (an interrupted export leaves nothing: its `.partial` file
/// is removed).
pub fn export(
    seq: Arc<Sequence>,
    path: PathBuf,
    kind: ExportKind,
    layered: fvv_export::LayeredParams,
    relit: fvv_export::RelitParams,
    wake: Wake,
) -> std::io::Result<Job<Exported>> {
    Job::start("fvv-export", wake, move |progress, out| {
        let r = match kind {
            ExportKind::Layered => fvv_export::export_layered(&seq, &path, &layered, progress),
            ExportKind::Relit => fvv_export::export_relit(&seq, &path, &relit, progress),
            ExportKind::Both => fvv_export::export_both(&seq, &path, &layered, &relit, progress),
        };
        out.send(r.map_err(|e| e.to_string()));
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn a_job_reports_wakes_and_ends() {
        let wakes = Arc::new(AtomicUsize::new(0));
        let w = wakes.clone();
        let job: Job<usize> = Job::start(
            "test-job",
            Arc::new(move || {
                w.fetch_add(1, Ordering::Relaxed);
            }),
            |progress, out| {
                progress.start(3);
                for i in 0..3 {
                    progress.advance();
                    out.send(i);
                }
            },
        )
        .expect("thread");
        let mut got = Vec::new();
        loop {
            let (msgs, ended) = job.poll();
            got.extend(msgs);
            if ended {
                break;
            }
            std::thread::yield_now();
        }
        assert_eq!(got, vec![0, 1, 2]);
        assert_eq!(job.progress().done(), 3);
        // start + 3 advances + 3 sends + the last wake.
        assert_eq!(wakes.load(Ordering::Relaxed), 8);
    }

    #[test]
    fn dropping_a_job_cancels_and_joins_it() {
        let stopped = Arc::new(AtomicUsize::new(0));
        let s = stopped.clone();
        let job: Job<()> = Job::start("test-cancel", no_wake(), move |progress, _| {
            while !progress.is_cancelled() {
                std::thread::yield_now();
            }
            s.store(1, Ordering::Relaxed);
        })
        .expect("thread");
        drop(job);
        assert_eq!(stopped.load(Ordering::Relaxed), 1, "joined after cancel");
    }
}
