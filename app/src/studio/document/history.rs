//! The undo history: what one step holds, and undoing or redoing it.

use std::collections::BTreeMap;
use std::sync::Arc;

use fvv_core::labels::LabelMap;
use fvv_core::paint::{LabelEdit, Rect};
use fvv_core::project::{MaterialEntry, RelightSettings};

use super::{Changes, Command, Document};

/// One undo step.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Edit {
    Labels {
        frame: usize,
        edit: LabelEdit,
        /// The frame had no label map before this edit.
        created: bool,
        /// The edit made a propagated frame a keyframe; its confidence before.
        promoted: Option<Option<f32>>,
    },
    /// Whole-frame changes: a propagation run, a keyframe flag.
    Frames(Vec<FrameChange>),
    Materials {
        before: Vec<MaterialEntry>,
        after: Vec<MaterialEntry>,
        /// Texels cleared by a delete, per frame.
        cleared: Vec<(usize, LabelEdit)>,
    },
    /// Relighting settings: materials' k_d, i_s and ρ, σ, the preview's
    /// lights, an estimate. They are small, so a step holds both states.
    Relight {
        before: Box<RelightSettings>,
        after: Box<RelightSettings>,
    },
}

/// One frame's state before (`[0]`) and after (`[1]`) an [`Edit::Frames`].
#[derive(Debug, Clone, PartialEq)]
pub(super) struct FrameChange {
    pub(super) frame: usize,
    pub(super) labels: LabelsChange,
    pub(super) keyframe: [bool; 2],
    pub(super) confidence: [Option<f32>; 2],
    pub(super) iou: [Option<f32>; 2],
}

/// How a frame's label map changed.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum LabelsChange {
    Same,
    /// The frame had no map. The map is held here while the change is
    /// undone and handed back to the document on redo, so the history
    /// never keeps a second copy of it.
    Created(Option<Arc<LabelMap>>),
    /// The texels that differ: index, before, after. Propagation mostly
    /// moves boundaries, so this is usually far smaller than a map.
    Diff(Vec<(u32, u8, u8)>),
    /// The other map (after while undone, before while done), swapped
    /// with the document's: cheaper than a diff when most texels change.
    Swap(Arc<LabelMap>),
}

impl Document {
    /// Undo or redo (not while a stroke is open).
    pub(super) fn history_command(&mut self, cmd: Command) -> Result<Changes, String> {
        let mut ch = Changes::default();
        match cmd {
            Command::Undo => {
                if self.stroke.is_some() {
                    return Ok(ch);
                }
                self.merging = None;
                if let Some(mut e) = self.undo.pop() {
                    ch = self.revert(&mut e, true);
                    self.redo.push(e);
                    self.revision += 1;
                }
            }
            Command::Redo => {
                if self.stroke.is_some() {
                    return Ok(ch);
                }
                if let Some(mut e) = self.redo.pop() {
                    ch = self.revert(&mut e, false);
                    self.undo.push(e);
                    self.revision += 1;
                }
            }
            // The other commands are dispatched to their own families.
            _ => {}
        }
        Ok(ch)
    }

    /// Undoes (`back`) or redoes an edit; returns what to redraw.
    pub(super) fn revert(&mut self, e: &mut Edit, back: bool) -> Changes {
        let mut ch = Changes::default();
        match e {
            Edit::Frames(changes) => {
                let side = usize::from(!back);
                for c in changes {
                    let f = c.frame;
                    match &mut c.labels {
                        LabelsChange::Same => {}
                        LabelsChange::Created(held) => {
                            if back {
                                *held = self.data.labels.remove(&f).map(|(m, _)| m);
                            } else if let Some(m) = held.take() {
                                self.data.labels.insert(f, (m, c.keyframe[1]));
                            }
                        }
                        LabelsChange::Swap(other) => {
                            if let Some((m, _)) = self.data.labels.get_mut(&f) {
                                std::mem::swap(m, other);
                            }
                        }
                        LabelsChange::Diff(texels) => {
                            if let Some((m, _)) = self.data.labels.get_mut(&f) {
                                let m = Arc::make_mut(m);
                                for &(i, before, after) in texels.iter() {
                                    if let Some(v) = m.ids.get_mut(i as usize) {
                                        *v = if back { before } else { after };
                                    }
                                }
                            }
                        }
                    }
                    if let Some((_, key)) = self.data.labels.get_mut(&f) {
                        *key = c.keyframe[side];
                    }
                    set_or_remove(&mut self.data.confidence, f, c.confidence[side]);
                    set_or_remove(&mut self.truth_iou, f, c.iou[side]);
                    if f == self.data.view.frame {
                        ch.all = true;
                    }
                }
            }
            Edit::Labels {
                frame,
                edit,
                created,
                promoted,
            } => {
                if let Some(confidence) = promoted {
                    if let Some((_, key)) = self.data.labels.get_mut(frame) {
                        *key = !back;
                    }
                    let c = if back { *confidence } else { None };
                    set_or_remove(&mut self.data.confidence, *frame, c);
                }
                if back && *created {
                    self.data.labels.remove(frame);
                } else {
                    let entry = self.data.labels.entry(*frame).or_insert_with(|| {
                        (
                            Arc::new(LabelMap::new(self.data.uv_size, self.data.uv_size)),
                            true,
                        )
                    });
                    let map = Arc::make_mut(&mut entry.0);
                    if back {
                        edit.undo(map);
                    } else {
                        edit.redo(map);
                    }
                }
                if *frame == self.data.view.frame {
                    ch.all = true;
                }
            }
            Edit::Materials {
                before,
                after,
                cleared,
            } => {
                self.data.materials = if back { before.clone() } else { after.clone() };
                for (f, edit) in cleared {
                    if let Some((map, _)) = self.data.labels.get_mut(f) {
                        let map = Arc::make_mut(map);
                        if back {
                            edit.undo(map);
                        } else {
                            edit.redo(map);
                        }
                    }
                }
                if self.selected.is_some_and(|id| self.material(id).is_none()) {
                    self.selected = self.data.materials.first().map(|m| m.id);
                }
                ch.all = true;
            }
            Edit::Relight { before, after } => {
                // The views derive what they show from these settings, so
                // nothing needs redrawing here.
                self.data.relight = if back {
                    (**before).clone()
                } else {
                    (**after).clone()
                };
            }
        }
        ch
    }
}

pub(super) fn set_or_remove(map: &mut BTreeMap<usize, f32>, k: usize, v: Option<f32>) {
    match v {
        Some(v) => {
            map.insert(k, v);
        }
        None => {
            map.remove(&k);
        }
    }
}

/// The edit that turns `before` into `after` (same size), over the tight
/// rectangle of the texels that differ.
pub(super) fn edit_between(before: &LabelMap, after: &LabelMap) -> LabelEdit {
    let w = before.width as usize;
    let mut rect = Rect::empty();
    for (i, (a, b)) in before.ids.iter().zip(&after.ids).enumerate() {
        if a != b {
            let (x, y) = ((i % w) as u32, (i / w) as u32);
            rect = rect.union(Rect {
                x0: x,
                y0: y,
                x1: x + 1,
                y1: y + 1,
            });
        }
    }
    let grab = |m: &LabelMap| -> Vec<u8> {
        (rect.y0..rect.y1)
            .flat_map(|y| {
                let row = y as usize * w;
                m.ids[row + rect.x0 as usize..row + rect.x1 as usize]
                    .iter()
                    .copied()
            })
            .collect()
    };
    LabelEdit {
        rect,
        before: grab(before),
        after: grab(after),
    }
}
