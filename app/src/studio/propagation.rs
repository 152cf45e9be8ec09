//! Propagation from the studio: starting a run from the document's
//! keyframes, taking its live previews, and landing its results as one
//! undo step.

use std::collections::BTreeMap;
use std::ops::Range;
use std::sync::Arc;
use std::time::{Duration, Instant};

use fvv_core::flow::Preset;
use fvv_core::labels::LabelMap;

use super::jobs::{self, Job, PropagateMsg, PropagateOutcome, PropagationInput};
use super::{Command, Document, PropagatedFrame, Propagation, StudioApp};

/// The propagation presets offered, fastest first.
pub(super) const PRESETS: [(Preset, &str); 3] = [
    (Preset::Fast, "Fast"),
    (Preset::Medium, "Medium"),
    (Preset::Accurate, "Accurate"),
];

/// The name a preset is shown by.
pub(super) fn preset_name(p: Preset) -> &'static str {
    PRESETS
        .iter()
        .find(|(q, _)| *q == p)
        .map_or("Medium", |(_, n)| n)
}

/// A propagation run and what it has shown so far.
pub(super) struct PropagationRun {
    pub(super) job: Job<PropagateMsg>,
    /// The frames it produces.
    pub(super) range: Range<usize>,
    /// The keyframes it started from.
    pub(super) keyframes: Arc<BTreeMap<usize, LabelMap>>,
    /// Made a keyframe when the results land ("from this frame on").
    pub(super) promote: Option<usize>,
    pub(super) preset: Preset,
    pub(super) started: Instant,
    /// The UI frame that first showed its Cancel button.
    pub(super) cancel_shown_on: Option<u64>,
    /// Confidence and IoU of the frames finished so far.
    pub(super) live: BTreeMap<usize, (f32, Option<f32>)>,
    /// The finished run's doubt per propagated frame, until it lands.
    pub(super) doubt: Vec<(usize, super::Doubt)>,
    /// The artist pressed Cancel: whatever still comes back is dropped.
    pub(super) cancelled: bool,
    /// The truth's and the labels' material ids, when they do not match.
    pub(super) mismatch: Option<(Vec<u8>, Vec<u8>)>,
    /// Results waiting for a stroke in progress to end.
    pub(super) ready: Option<Propagation>,
}

/// Says that IoU is not shown because the ids do not match, if so.
pub(super) fn mismatch_note(m: Option<&(Vec<u8>, Vec<u8>)>) -> Option<String> {
    let (truth, labels) = m?;
    let list = |v: &[u8]| v.iter().map(u8::to_string).collect::<Vec<_>>().join(", ");
    Some(format!(
        "No IoU is plotted: the scene's ground truth numbers its materials {} and this project {}, so they cannot be compared",
        list(truth),
        list(labels)
    ))
}

/// The message shown when a run's results land.
fn landing_summary(doc: &Document, run: &PropagationRun, p: &Propagation) -> String {
    let landing: Vec<&PropagatedFrame> = p
        .frames
        .iter()
        .filter(|r| !doc.is_keyframe(r.frame))
        .collect();
    let n = landing.len();
    let mut s = format!(
        "Propagated {n} frame{} in {:.1} s ({})",
        if n == 1 { "" } else { "s" },
        run.started.elapsed().as_secs_f32(),
        preset_name(run.preset)
    );
    if let Some(worst) = landing
        .iter()
        .min_by(|a, b| a.confidence.total_cmp(&b.confidence))
    {
        s.push_str(&format!(
            "; lowest expected mIoU {:.3} at frame {}",
            worst.confidence, worst.frame
        ));
    }
    if let Some(f) = p.promote {
        s.push_str(&format!("; frame {f} is now a keyframe"));
    }
    let kept = p.frames.len() - n;
    if kept > 0 {
        s.push_str(&format!(
            "; {kept} frame{} painted meanwhile kept as painted",
            if kept == 1 { "" } else { "s" }
        ));
    }
    let stale = run
        .keyframes
        .iter()
        .any(|(f, m)| doc.data.labels.get(f).is_none_or(|(l, _)| **l != *m));
    if stale {
        s.push_str(". Keyframes were edited while it ran: propagate again to carry those edits");
    }
    if let Some(note) = mismatch_note(run.mismatch.as_ref()) {
        s.push_str(". ");
        s.push_str(&note);
    }
    s.push_str(". Undo reverts it.");
    s
}

impl StudioApp {
    /// Starts a propagation run over every frame (`from` None) or from
    /// `from` on, which then becomes a keyframe. Explains instead when
    /// there is nothing to propagate.
    pub(super) fn start_propagation(&mut self, from: Option<usize>) {
        let Some(o) = &mut self.open else {
            return;
        };
        if o.propagation.is_some() {
            return;
        }
        let frames = o.seq.frames();
        let mut keyframes: BTreeMap<usize, LabelMap> = o
            .doc
            .data
            .labels
            .iter()
            .filter(|(_, (_, key))| *key)
            .map(|(&f, (m, _))| (f, LabelMap::clone(m)))
            .collect();
        let (range, promote): (Range<usize>, Option<usize>) = match from {
            None => (0..frames, None),
            Some(f) => {
                let Some((m, key)) = o.doc.data.labels.get(&f) else {
                    self.message = Some(format!(
                        "Frame {f} has no labels to propagate from: paint it first (it becomes a keyframe), or use Propagate all frames."
                    ));
                    return;
                };
                keyframes.insert(f, LabelMap::clone(m));
                (f..frames, (!key).then_some(f))
            }
        };
        if keyframes.is_empty() {
            self.message = Some(
                "No keyframe yet: paint the materials on one frame (a painted frame becomes a keyframe), then propagate them to the others."
                    .into(),
            );
            return;
        }
        if keyframes.values().all(|m| m.ids.iter().all(|&v| v == 0)) {
            self.message = Some(
                "The keyframes have no painted texels yet: paint some materials first.".into(),
            );
            return;
        }
        if range.clone().all(|f| keyframes.contains_key(&f)) {
            self.message = Some(
                "Every frame in range is a keyframe, so there is nothing to propagate. Clear a frame's keyframe flag to let propagation redo it."
                    .into(),
            );
            return;
        }
        let keyframes = Arc::new(keyframes);
        let input = PropagationInput {
            seq: o.seq.clone(),
            uv_size: o.doc.data.uv_size,
            range: range.clone(),
            keyframes: keyframes.clone(),
            preset: self.preset,
            tops: o.tops.clone(),
            palette: o.doc.palette(),
            opacity: o.doc.data.settings.overlay_opacity,
        };
        match jobs::propagation(input, self.wake.clone()) {
            Ok(job) => {
                o.propagation = Some(PropagationRun {
                    job,
                    range,
                    keyframes,
                    promote,
                    preset: self.preset,
                    started: Instant::now(),
                    cancel_shown_on: None,
                    live: BTreeMap::new(),
                    doubt: Vec::new(),
                    cancelled: false,
                    mismatch: None,
                    ready: None,
                });
            }
            Err(e) => self.message = Some(format!("Could not start propagation: {e}")),
        }
    }

    /// Takes what the propagation job reported. Runs after the panels, so
    /// a Cancel clicked this frame wins over results that arrived
    /// meanwhile; and not before the frame after the one that first showed
    /// Cancel, so the artist can always stop a run before it lands.
    pub(super) fn poll_propagation(&mut self, frame_nr: u64) {
        let Some(o) = &mut self.open else {
            return;
        };
        let Some(run) = &mut o.propagation else {
            return;
        };
        // Headless there is no Cancel button to wait for.
        if self.ctx.is_some() && run.cancel_shown_on.is_none_or(|f| f >= frame_nr) && !run.cancelled
        {
            self.repaint_after(Duration::ZERO);
            return;
        }
        let (msgs, ended) = run.job.poll();
        let mut finished = ended;
        for msg in msgs {
            match msg {
                PropagateMsg::Frame(m) => {
                    run.live.insert(m.frame, (m.confidence, m.iou));
                    if run.mismatch.is_none() {
                        run.mismatch = m.mismatch;
                    }
                    let size = [m.preview.width() as usize, m.preview.height() as usize];
                    let img = egui::ColorImage::from_rgba_unmultiplied(size, m.preview.as_raw());
                    match (&mut o.preview, &self.ctx) {
                        (Some((f, t)), _) => {
                            *f = m.frame;
                            t.set(img, egui::TextureOptions::LINEAR);
                        }
                        (None, Some(ctx)) => {
                            let t = ctx.load_texture(
                                "propagation-preview",
                                img,
                                egui::TextureOptions::LINEAR,
                            );
                            o.preview = Some((m.frame, t));
                        }
                        (None, None) => {}
                    }
                }
                PropagateMsg::Finished(outcome) => {
                    finished = true;
                    match outcome {
                        _ if run.cancelled => {
                            self.message =
                                Some("Propagation cancelled; the document is unchanged.".into());
                        }
                        PropagateOutcome::Cancelled => {
                            self.message =
                                Some("Propagation cancelled; the document is unchanged.".into());
                        }
                        PropagateOutcome::Failed(e) => {
                            self.message =
                                Some(format!("Propagation failed, nothing was changed: {e}"));
                        }
                        PropagateOutcome::Done(mut results) => {
                            let start = run.range.start;
                            run.doubt = results
                                .iter_mut()
                                .enumerate()
                                .filter(|(i, _)| !run.keyframes.contains_key(&(start + i)))
                                .map(|(i, r)| (start + i, Arc::new(std::mem::take(&mut r.doubt))))
                                .collect();
                            run.ready = Some(Propagation {
                                frames: results
                                    .into_iter()
                                    .enumerate()
                                    .map(|(i, r)| (start + i, r))
                                    .filter(|(f, _)| !run.keyframes.contains_key(f))
                                    .map(|(frame, r)| PropagatedFrame {
                                        frame,
                                        labels: r.labels,
                                        confidence: r.expected_miou,
                                    })
                                    .collect(),
                                iou: run
                                    .live
                                    .iter()
                                    .filter_map(|(&f, &(_, iou))| Some((f, iou?)))
                                    .collect(),
                                promote: run.promote,
                            });
                        }
                    }
                }
            }
        }
        if let Some(p) = run.ready.take() {
            if o.doc.stroking() {
                // Land after the stroke: it holds undo records of its frame.
                run.ready = Some(p);
                self.repaint_after(Duration::from_millis(50));
                return;
            }
            let summary = landing_summary(&o.doc, run, &p);
            o.truth_note = mismatch_note(run.mismatch.as_ref());
            let doubt = std::mem::take(&mut run.doubt);
            o.propagation = None;
            self.apply(Command::ApplyPropagation(p).into());
            if let Some(o) = &mut self.open {
                o.doubt.extend(doubt);
                o.overlay_frame = None;
            }
            self.message = Some(summary);
        } else if finished {
            o.propagation = None;
        }
    }

    /// Asks for another frame after `d` (nothing headless).
    pub(super) fn repaint_after(&self, d: Duration) {
        if let Some(ctx) = &self.ctx {
            ctx.request_repaint_after(d);
        }
    }
}
