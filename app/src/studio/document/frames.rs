//! Frame commands: the current frame, settings, keyframe flags, and landing a propagation run as one undo step.

use std::sync::Arc;

use super::history::{Edit, FrameChange, LabelsChange};
use super::{Changes, Command, Document, Propagation};

impl Document {
    /// A command on frames or settings.
    pub(super) fn frame_command(&mut self, cmd: Command) -> Result<Changes, String> {
        let mut ch = Changes::default();
        match cmd {
            Command::SetFrame(f) if self.stroke.is_none() && f != self.data.view.frame => {
                self.data.view.frame = f;
                ch.frame = true;
            }
            Command::Settings(s) => {
                if s.overlay_opacity != self.data.settings.overlay_opacity {
                    ch.all = true;
                }
                self.data.settings = s;
            }
            Command::SetKeyframe(f, on) => {
                if self.stroke.is_some() {
                    return Ok(ch);
                }
                ch = self.set_keyframe(f, on)?;
            }
            Command::ApplyPropagation(p) => ch = self.apply_propagation(p)?,
            // The other commands are dispatched to their own families.
            _ => {}
        }
        Ok(ch)
    }

    fn set_keyframe(&mut self, f: usize, on: bool) -> Result<Changes, String> {
        let Some((_, key)) = self.data.labels.get(&f) else {
            return Err(format!(
                "frame {f} has no labels yet: paint it, and it becomes a keyframe"
            ));
        };
        if *key == on {
            return Ok(Changes::default());
        }
        let confidence = self.data.confidence.get(&f).copied();
        let iou = self.truth_iou.get(&f).copied();
        let mut e = Edit::Frames(vec![FrameChange {
            frame: f,
            labels: LabelsChange::Same,
            keyframe: [!on, on],
            // A keyframe is the artist's word, not an estimate.
            confidence: [confidence, if on { None } else { confidence }],
            iou: [iou, iou],
        }]);
        let ch = self.revert(&mut e, false);
        self.push(e);
        Ok(ch)
    }

    fn apply_propagation(&mut self, p: Propagation) -> Result<Changes, String> {
        if self.stroke.is_some() {
            return Err("finish the stroke before propagated labels land".into());
        }
        let size = self.data.uv_size;
        if let Some(bad) = p
            .frames
            .iter()
            .find(|r| r.labels.width != size || r.labels.height != size)
        {
            return Err(format!(
                "propagated labels of frame {} are {}x{}, the project's labels are {size}²",
                bad.frame, bad.labels.width, bad.labels.height
            ));
        }
        // A material deleted while the run was going: its texels become
        // unlabelled, as the delete did everywhere else.
        let mut known = [false; 256];
        known[0] = true;
        for m in &self.data.materials {
            known[m.id as usize] = true;
        }
        let mut changes = Vec::new();
        let mut touched = std::collections::BTreeSet::new();
        for r in p.frames {
            let f = r.frame;
            let mut labels = r.labels;
            for v in &mut labels.ids {
                if !known[*v as usize] {
                    *v = 0;
                }
            }
            // NaN and values out of range cannot be saved.
            let c = if r.confidence.is_finite() {
                r.confidence.clamp(0.0, 1.0)
            } else {
                0.0
            };
            if self.damaged.contains_key(&f) {
                // A damaged frame waits for the artist.
                continue;
            }
            let change = match self.data.labels.get(&f) {
                Some((_, true)) => continue,
                Some((old, false)) => {
                    let n = old
                        .ids
                        .iter()
                        .zip(&labels.ids)
                        .filter(|(a, b)| a != b)
                        .count();
                    if n == 0 {
                        LabelsChange::Same
                    } else if n * std::mem::size_of::<(u32, u8, u8)>() < old.ids.len() {
                        LabelsChange::Diff(
                            old.ids
                                .iter()
                                .zip(&labels.ids)
                                .enumerate()
                                .filter(|(_, (a, b))| a != b)
                                .map(|(i, (&a, &b))| (i as u32, a, b))
                                .collect(),
                        )
                    } else {
                        LabelsChange::Swap(Arc::new(labels))
                    }
                }
                None => LabelsChange::Created(Some(Arc::new(labels))),
            };
            touched.insert(f);
            changes.push(FrameChange {
                frame: f,
                labels: change,
                keyframe: [false, false],
                confidence: [self.data.confidence.get(&f).copied(), Some(c)],
                iou: [self.truth_iou.get(&f).copied(), p.iou.get(&f).copied()],
            });
        }
        if let Some(f) = p.promote
            && let Some((_, false)) = self.data.labels.get(&f)
            && !touched.contains(&f)
        {
            touched.insert(f);
            let confidence = self.data.confidence.get(&f).copied();
            let iou = self.truth_iou.get(&f).copied();
            changes.push(FrameChange {
                frame: f,
                labels: LabelsChange::Same,
                keyframe: [false, true],
                confidence: [confidence, None],
                iou: [iou, p.iou.get(&f).copied().or(iou)],
            });
        }
        // Scores of the keyframes the run measured.
        for (&f, &v) in &p.iou {
            if !touched.contains(&f) && self.is_keyframe(f) {
                let before = self.truth_iou.get(&f).copied();
                if before != Some(v) {
                    let confidence = self.data.confidence.get(&f).copied();
                    changes.push(FrameChange {
                        frame: f,
                        labels: LabelsChange::Same,
                        keyframe: [true, true],
                        confidence: [confidence, confidence],
                        iou: [before, Some(v)],
                    });
                }
            }
        }
        if changes.is_empty() {
            return Ok(Changes::default());
        }
        let mut e = Edit::Frames(changes);
        let ch = self.revert(&mut e, false);
        self.push(e);
        Ok(ch)
    }
}
