//! The *As played* mode of the 3D view: the frame drawn by the player's
//! renderer from the λ layers a layered export would write, blended for
//! the orbit camera by the export's rule, k and γ (natural neighbours by
//! default; `fvv export --blend` names the others). The layers are
//! built (or read from the sequence's cache) on a background job, one
//! frame at a time; while the next frame is being built the view keeps
//! the last one, as a player that falls behind does. What the view does
//! not show is the block compression of the package (`fvv eval --package`
//! measures what that costs).

use std::sync::Arc;

use fvv_core::camera::Camera;
use fvv_core::mesh::Topology;
use fvv_core::project::ProjectData;
use fvv_core::render::RenderParams;
use fvv_core::sequence::Sequence;

use super::jobs::{Job, Wake};
use super::view3d::{PlayedFrame, PlayedView};
use super::{StudioApp, ViewMode};

/// The layered export's parameters for a project: the exporter's defaults
/// (λ 4, natural-neighbour blending, k 3, γ 0.7, ASTC 8x8) at the
/// project's UV size, within what the package holds.
#[must_use]
pub fn layered_params(data: &ProjectData) -> fvv_export::LayeredParams {
    fvv_export::LayeredParams {
        uv_size: data.uv_size.min(fvv_package::MAX_TEXTURE_SIZE),
        ..fvv_export::LayeredParams::default()
    }
}

/// How the player blends a package written with `p`: what its manifest
/// says, read back as the player does.
#[must_use]
pub fn render_params(p: &fvv_export::LayeredParams) -> RenderParams {
    RenderParams {
        k: p.blend.k as usize,
        gamma: p.blend.gamma,
        layers: p.layers,
        blend: fvv_player::player::blend_rule(p.blend.rule),
        ..RenderParams::default()
    }
}

type Built = Result<PlayedFrame, String>;

/// The mode's state in an open project.
pub(super) struct Played {
    topology: Arc<Topology>,
    cameras: Arc<Vec<Camera>>,
    /// The job building a frame's layers, and that frame.
    job: Option<(usize, Job<Built>)>,
    /// The frame last handed to the 3D view.
    shown: Option<Arc<PlayedFrame>>,
    /// The frame whose layers could not be built, and why.
    failed: Option<(usize, String)>,
}

impl Played {
    pub(super) fn new(seq: &Sequence) -> Self {
        Self {
            topology: seq.scene().topology.clone(),
            cameras: Arc::new(seq.cameras().to_vec()),
            job: None,
            shown: None,
            failed: None,
        }
    }

    /// A frame's layers are being built.
    pub(super) fn busy(&self) -> bool {
        self.job.is_some()
    }
}

fn build(
    seq: Arc<Sequence>,
    topology: Arc<Topology>,
    frame: usize,
    params: &fvv_export::LayeredParams,
    wake: Wake,
) -> std::io::Result<Job<Built>> {
    let (size, layers) = (params.uv_size, params.layers);
    Job::start("fvv-played", wake, move |progress, out| {
        progress.start(1);
        let built = seq
            .layer_stack(frame, size, layers)
            .and_then(|stack| Ok((stack, seq.positions(frame)?)))
            .map(|(stack, positions)| PlayedFrame {
                frame,
                stack,
                topology,
                positions,
            })
            .map_err(|e| format!("frame {frame}'s layers: {e}"));
        progress.advance();
        out.send(built);
    })
}

impl StudioApp {
    /// In the *As played* mode: takes a finished frame to the 3D view and
    /// starts building the shown frame's layers when the view has others.
    pub(super) fn refresh_played(&mut self) {
        let Some(o) = &mut self.open else {
            return;
        };
        if o.relight.mode != ViewMode::Played {
            return;
        }
        let p = &mut o.played;
        if let Some((frame, job)) = &p.job {
            let (msgs, ended) = job.poll();
            for m in msgs {
                match m {
                    Ok(f) => {
                        let f = Arc::new(f);
                        if let Ok(mut pending) = self.pending3d.lock() {
                            pending.played = Some(f.clone());
                        }
                        p.shown = Some(f);
                        p.failed = None;
                    }
                    Err(e) => {
                        self.message = Some(format!("The played view could not be drawn: {e}"));
                        p.failed = Some((*frame, e));
                    }
                }
            }
            if !ended {
                return;
            }
            p.job = None;
        }
        let frame = o.doc.data.view.frame;
        let has = p.shown.as_ref().is_some_and(|f| f.frame == frame)
            || p.failed.as_ref().is_some_and(|(f, _)| *f == frame);
        if has {
            return;
        }
        match build(
            o.seq.clone(),
            p.topology.clone(),
            frame,
            &layered_params(&o.doc.data),
            self.wake.clone(),
        ) {
            Ok(job) => p.job = Some((frame, job)),
            Err(e) => {
                self.message = Some(format!("Could not start building the played view: {e}"));
                p.failed = Some((frame, e.to_string()));
            }
        }
    }

    /// How the 3D view draws in the *As played* mode from `viewer`; none
    /// until a frame's layers have been built.
    pub(super) fn played_view(&self, viewer: Camera) -> Option<PlayedView> {
        let o = self.open.as_ref()?;
        o.played.shown.as_ref()?;
        Some(PlayedView {
            viewer,
            cameras: o.played.cameras.clone(),
            params: render_params(&layered_params(&o.doc.data)),
        })
    }

    /// The frame whose layers the *As played* view was last given.
    #[must_use]
    pub fn played_frame(&self) -> Option<Arc<PlayedFrame>> {
        self.open.as_ref()?.played.shown.clone()
    }

    /// Why the player's renderer refused what it was given, if it did.
    #[must_use]
    pub fn played_error(&self) -> Option<String> {
        self.pending3d.lock().ok()?.played_error.clone()
    }
}
