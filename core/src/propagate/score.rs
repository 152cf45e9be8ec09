//! Scoring propagated labels against ground truth, beside two baselines:
//! copying the first keyframe to every frame, and a hard nearest-neighbour
//! warp of it along the frame-to-frame flow. Scores are the mean IoU over
//! the materials present in the truth and the boundary F-measure (see
//! [`crate::metrics::label_scores`]), per frame, averaged, and per
//! material at the last frame.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::flow::{Flow, FlowError, FlowParams, flow_with_confidence, gray_from_rgba};
use crate::labels::LabelMap;
use crate::metrics::{LabelScores, MetricError, label_scores};
use crate::progress::Progress;
use crate::sequence::{SequenceError, TopLayers, UvGrid};

/// Nearest-neighbour warp of a label map by a flow: the hard-warp baseline.
#[must_use]
pub fn hard_warp(labels: &LabelMap, flow: &Flow) -> LabelMap {
    let (w, h) = (labels.width as usize, labels.height as usize);
    let ids = (0..w * h)
        .map(|i| {
            let [dx, dy] = flow.uv[i];
            let x = ((i % w) as f32 + dx).round().clamp(0.0, (w - 1) as f32) as usize;
            let y = ((i / w) as f32 + dy).round().clamp(0.0, (h - 1) as f32) as usize;
            labels.ids[y * w + x]
        })
        .collect();
    LabelMap {
        width: labels.width,
        height: labels.height,
        ids,
    }
}

/// One frame's scores.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameScore {
    /// The frame.
    pub frame: usize,
    /// Mean IoU over the materials present in the truth.
    pub miou: f64,
    /// Boundary F-measure.
    pub boundary_f: f64,
}

/// The last frame's scores, with IoU per material id.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LastFrameScore {
    /// The frame.
    pub frame: usize,
    /// Mean IoU over the materials present in the truth.
    pub miou: f64,
    /// Boundary F-measure.
    pub boundary_f: f64,
    /// IoU per material id.
    pub per_material: BTreeMap<u8, f64>,
}

/// Means over the frames scored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MeanScore {
    /// Mean of the per-frame mIoU.
    pub miou: f64,
    /// Mean of the per-frame boundary F.
    pub boundary_f: f64,
}

/// One method's scores over a sequence.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodScores {
    /// The last frame scored (`None` when no frame was).
    pub last_frame: Option<LastFrameScore>,
    /// Means over the frames.
    pub mean: MeanScore,
    /// Every frame, in order.
    pub per_frame: Vec<FrameScore>,
}

impl MethodScores {
    /// One method's scores from its per-frame scores, in frame order.
    #[must_use]
    pub fn of(per_frame: &[(usize, LabelScores)]) -> Self {
        let n = per_frame.len().max(1) as f64;
        Self {
            last_frame: per_frame.last().map(|(f, s)| LastFrameScore {
                frame: *f,
                miou: s.miou,
                boundary_f: s.boundary_f,
                per_material: s.per_material.iter().copied().collect(),
            }),
            mean: MeanScore {
                miou: per_frame.iter().map(|p| p.1.miou).sum::<f64>() / n,
                boundary_f: per_frame.iter().map(|p| p.1.boundary_f).sum::<f64>() / n,
            },
            per_frame: per_frame
                .iter()
                .map(|(f, s)| FrameScore {
                    frame: *f,
                    miou: s.miou,
                    boundary_f: s.boundary_f,
                })
                .collect(),
        }
    }
}

/// Propagation against ground truth, beside the baselines.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PropagationScores {
    /// The propagated labels.
    pub ours: MethodScores,
    /// The first keyframe copied to every frame.
    pub copy: MethodScores,
    /// The first keyframe warped frame to frame by the flow, nearest texel.
    pub hard_warp: MethodScores,
}

/// Why scoring failed.
#[derive(Debug, thiserror::Error)]
pub enum ScoreError {
    /// No ground truth for a frame.
    #[error("frame {0} has no ground truth (the scene's labels_uv) to score against")]
    NoTruth(usize),
    /// The truth is another size than the labels.
    #[error("frame {frame}'s ground truth is {truth:?} texels but the labels are {labels:?}")]
    TruthSize {
        /// The frame.
        frame: usize,
        /// Truth width and height.
        truth: (u32, u32),
        /// Labels width and height.
        labels: (u32, u32),
    },
    /// Loading a frame's truth or top layer.
    #[error("frame {frame}: {source}")]
    Frame {
        /// The frame.
        frame: usize,
        /// What went wrong.
        source: Box<SequenceError>,
    },
    /// The flow of the hard-warp baseline.
    #[error(transparent)]
    Flow(#[from] FlowError),
    /// The label scores.
    #[error(transparent)]
    Metric(#[from] MetricError),
    /// The caller cancelled.
    #[error("cancelled")]
    Cancelled,
}

/// Frame f's ground truth, `None` where there is none.
pub type Truth<'a> = dyn Fn(usize) -> Result<Option<LabelMap>, SequenceError> + Sync + 'a;

/// What [`score_propagation`] compares.
pub struct ScoreRequest<'a> {
    /// The frames' top layers (for the hard-warp baseline's flow).
    pub sequence: &'a dyn TopLayers,
    /// The label grid.
    pub grid: &'a UvGrid,
    /// Labels of frames 0, 1, … (as many as are scored).
    pub labels: &'a [LabelMap],
    /// The labels the baselines start from (the first keyframe).
    pub baseline: &'a LabelMap,
    /// Frame f's ground truth, `None` where there is none.
    pub truth: &'a Truth<'a>,
    /// Flow of the hard-warp baseline.
    pub flow: &'a FlowParams,
    /// Boundary tolerance in texels (Chebyshev).
    pub tolerance: usize,
}

/// Scores one frame's labels against its truth, `None` where there is
/// none (an error): the score every method of [`score_propagation`] gets,
/// and what a folder of label maps from elsewhere is scored with.
pub fn score_frame(
    frame: usize,
    labels: &LabelMap,
    truth: Option<&LabelMap>,
    tolerance: usize,
) -> Result<LabelScores, ScoreError> {
    let truth = truth.ok_or(ScoreError::NoTruth(frame))?;
    if (truth.width, truth.height) != (labels.width, labels.height) {
        return Err(ScoreError::TruthSize {
            frame,
            truth: (truth.width, truth.height),
            labels: (labels.width, labels.height),
        });
    }
    Ok(label_scores(labels, truth, tolerance)?)
}

/// Scores `req.labels` frame by frame against the truth, beside the copy
/// and hard-warp baselines. `progress` counts frames and can cancel.
pub fn score_propagation(
    req: &ScoreRequest<'_>,
    progress: &Progress,
) -> Result<PropagationScores, ScoreError> {
    let (w, h) = (req.grid.width, req.grid.height);
    let frame_err = |frame: usize| {
        move |source: SequenceError| ScoreError::Frame {
            frame,
            source: Box::new(source),
        }
    };
    let mut ours = Vec::new();
    let mut copy = Vec::new();
    let mut warp = Vec::new();
    let mut hard = req.baseline.clone();
    let mut prev_top = None;
    progress.start(req.labels.len());
    for (f, labels) in req.labels.iter().enumerate() {
        progress.check().map_err(|_| ScoreError::Cancelled)?;
        let truth = (req.truth)(f)
            .map_err(frame_err(f))?
            .ok_or(ScoreError::NoTruth(f))?;
        if (truth.width, truth.height) != (w, h) {
            return Err(ScoreError::TruthSize {
                frame: f,
                truth: (truth.width, truth.height),
                labels: (w, h),
            });
        }
        let cur = req.sequence.top_layer(f, req.grid).map_err(frame_err(f))?;
        if let Some(p) = &prev_top {
            let (cg, cv) = gray_from_rgba(&cur);
            let (pg, pv) = gray_from_rgba(p);
            let flow = flow_with_confidence(&cg, &cv, &pg, &pv, req.flow)?;
            hard = hard_warp(&hard, &flow);
            for (id, &c) in hard.ids.iter_mut().zip(&req.grid.covered) {
                if !c {
                    *id = 0;
                }
            }
        }
        prev_top = Some(cur);
        let score = |l: &LabelMap| score_frame(f, l, Some(&truth), req.tolerance);
        ours.push((f, score(labels)?));
        copy.push((f, score(req.baseline)?));
        warp.push((f, score(&hard)?));
        progress.advance();
    }
    Ok(PropagationScores {
        ours: MethodScores::of(&ours),
        copy: MethodScores::of(&copy),
        hard_warp: MethodScores::of(&warp),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::RgbaImage;

    #[test]
    fn scores_ours_and_baselines_per_frame() {
        // Two 4x1 frames; the truth moves its boundary one texel right.
        let img = RgbaImage::from_pixel(4, 1, image::Rgba([100, 100, 100, 1]));
        let frames = vec![img.clone(), img];
        let grid = UvGrid {
            width: 4,
            height: 1,
            covered: vec![true; 4],
            seams: Vec::new(),
            mesh: None,
        };
        let map = |ids: [u8; 4]| LabelMap {
            width: 4,
            height: 1,
            ids: ids.to_vec(),
        };
        let truths = [map([1, 1, 2, 2]), map([1, 1, 1, 2])];
        let labels = [map([1, 1, 2, 2]), map([1, 1, 1, 2])];
        let truth = |f: usize| Ok(truths.get(f).cloned());
        let s = score_propagation(
            &ScoreRequest {
                sequence: &frames,
                grid: &grid,
                labels: &labels,
                baseline: &labels[0],
                truth: &truth,
                flow: &FlowParams::default(),
                tolerance: 0,
            },
            &Progress::new(),
        )
        .expect("valid input");
        assert_eq!(s.ours.per_frame.len(), 2);
        assert_eq!(s.ours.mean.miou, 1.0);
        // Copy at frame 1: material 1 IoU 2/3, material 2 IoU 1/2.
        let last = s.copy.last_frame.expect("scored");
        assert!((last.per_material[&1] - 2.0 / 3.0).abs() < 1e-9);
        assert!((last.per_material[&2] - 0.5).abs() < 1e-9);
        assert!((s.copy.mean.miou - (1.0 + 7.0 / 12.0) / 2.0).abs() < 1e-9);
        // A frame without truth is an error that names it.
        let none = |_| Ok(None);
        let e = score_propagation(
            &ScoreRequest {
                truth: &none,
                sequence: &frames,
                grid: &grid,
                labels: &labels,
                baseline: &labels[0],
                flow: &FlowParams::default(),
                tolerance: 0,
            },
            &Progress::new(),
        )
        .expect_err("no truth");
        assert!(matches!(e, ScoreError::NoTruth(0)));
    }

    #[test]
    fn one_frame_is_scored_as_the_metric_says_or_refused() {
        let map = |w: u32, ids: &[u8]| LabelMap {
            width: w,
            height: 1,
            ids: ids.to_vec(),
        };
        let (pred, truth) = (map(4, &[1, 1, 2, 2]), map(4, &[1, 2, 2, 2]));
        let s = score_frame(3, &pred, Some(&truth), 1).expect("same size");
        assert_eq!(s, label_scores(&pred, &truth, 1).expect("metric"));
        // Material 1: 1 of 2, material 2: 2 of 3.
        assert!((s.miou - (0.5 + 2.0 / 3.0) / 2.0).abs() < 1e-12);
        assert!(matches!(
            score_frame(3, &pred, None, 1),
            Err(ScoreError::NoTruth(3))
        ));
        let e = score_frame(5, &map(3, &[1, 1, 2]), Some(&truth), 1).expect_err("size");
        assert!(
            matches!(
                e,
                ScoreError::TruthSize {
                    frame: 5,
                    truth: (4, 1),
                    labels: (3, 1)
                }
            ),
            "{e}"
        );
    }
}
