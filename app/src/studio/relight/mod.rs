//! Relighting in the studio: what the 3D view shows (captured, material
//! map, detail map, relit, a wipe between relit and captured), and the
//! background work behind it.
//!
//! Everything shown is derived from the document's relighting settings and
//! labels, compared each frame with what the shown results were made
//! from, so undo, redo and reopening need no bookkeeping, and only what
//! changed is recomputed:
//! - the frame's inputs (layer stack, surface, capture shadow map) are
//!   built once per frame and kept ([`work::FrameGeometry`]);
//! - a change of σ, of the frame's labels or of the capture strengths
//!   re-runs the detail filter on a background job; the latest request
//!   wins, a stale result is dropped, and the map shown meanwhile stays;
//! - a change of the lights, k_d, i_s or ρ only re-shades; shadow maps are
//!   rebuilt only when a light's direction or the frame changes;
//! - orbiting re-shades only when the shading depends on the viewer (some
//!   i_s > 0, or open sheets), at most every [`EYE_EVERY`] UI frames.
//!
//! Without a capture light in the scene nothing is de-shaded (the status
//! bar says so): the detail source is the top layer itself.

mod texture;
mod work;

use std::sync::Arc;

use glam::Vec3;
use image::RgbaImage;

use fvv_core::labels::LabelMap;
use fvv_core::relight::MaterialParams;

use super::document::Document;
use super::jobs::Job;
use super::{Command, Open, StudioApp};
pub use texture::{CpuRelit, GpuRelit, InputIds, RelitSource};
use work::{
    DetailInput, DetailKey, DetailMap, DetailMsg, EstimateInput, EstimateMsg, FrameGeometry,
    ShadeInput, ShadeKey, Shaded, Shadows,
};

/// A view change re-shades at most once in this many UI frames.
pub const EYE_EVERY: u64 = 4;
/// Frames whose inputs are kept.
const KEEP_FRAMES: usize = 2;

/// What the 3D view shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ViewMode {
    /// The label overlay on the top layer, as captured.
    #[default]
    Captured,
    /// Each material's label colour.
    Materials,
    /// The detail map, `0.5 + 2·k_D`.
    Detail,
    /// Relit under the preview's lights.
    Relit,
    /// Relit left of a line the artist drags, captured right of it.
    Wipe,
    /// What the player draws: the frame's λ layers blended for this view
    /// by the layered export's rule, k and γ (see `played`).
    Played,
}

impl ViewMode {
    /// Every mode with the name its button shows.
    pub const ALL: [(ViewMode, &'static str); 6] = [
        (ViewMode::Captured, "Captured"),
        (ViewMode::Materials, "Material map"),
        (ViewMode::Detail, "Detail map"),
        (ViewMode::Relit, "Relit"),
        (ViewMode::Wipe, "Wipe"),
        (ViewMode::Played, "As played"),
    ];

    fn needs_detail(self) -> bool {
        matches!(self, Self::Detail | Self::Relit | Self::Wipe)
    }

    fn needs_shading(self) -> bool {
        matches!(self, Self::Relit | Self::Wipe)
    }
}

/// Work the relighting has done since the project opened (the tests
/// check that only what changed is recomputed).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RelightStats {
    /// Estimate jobs started.
    pub estimates: usize,
    /// Detail jobs started.
    pub detail_runs: usize,
    /// Detail maps that landed (were shown).
    pub details_landed: usize,
    /// Detail maps that arrived after a newer request and were dropped.
    pub details_dropped: usize,
    /// Relit textures computed.
    pub shades: usize,
    /// Sets of light shadow maps built.
    pub shadow_builds: usize,
}

/// An estimate job, and whether the studio started it itself (the detail
/// map needed one) rather than the artist.
struct EstimateRun {
    job: Job<EstimateMsg>,
    auto: bool,
}

/// What the view texture of a mode was made from.
#[derive(Debug, Clone, PartialEq)]
enum Shown {
    Materials {
        frame: usize,
        labels: u64,
        colours: Vec<[u8; 3]>,
        guide: bool,
    },
    Detail(u64),
    Relit(usize),
    Wipe {
        relit: usize,
        guide: bool,
        eye: Vec3,
        size: [u32; 2],
        split: f32,
    },
}

/// The relighting state of an open project.
pub(super) struct Relight {
    /// What the 3D view shows.
    pub(super) mode: ViewMode,
    /// The wipe's split line, a fraction of the view's width from the left.
    pub(super) split: f32,
    /// Labelled frames the estimate reads (the shown one first).
    pub(super) estimate_frames: usize,
    /// Size of the 3D view in pixels, as last drawn.
    pub(super) view_size: [u32; 2],
    /// The artist is dragging the wipe's split line.
    pub(super) dragging_split: bool,
    geometry: Vec<Arc<FrameGeometry>>,
    /// The shown frame's labels as last seen (held, so any edit of the
    /// document's map gives it a new allocation), and their version.
    labels_seen: Option<(usize, Option<Arc<LabelMap>>)>,
    labels_version: u64,
    detail: Option<DetailMap>,
    detail_serial: u64,
    detail_job: Option<(DetailKey, Job<DetailMsg>)>,
    detail_failed: Option<DetailKey>,
    estimate: Option<EstimateRun>,
    /// The frame and labels version an automatic estimate was tried for.
    auto_tried: Option<(usize, u64)>,
    shadows: Option<Arc<Shadows>>,
    source: Option<Box<dyn RelitSource>>,
    /// What the source runs on.
    source_name: String,
    shade_job: Option<Job<Shaded>>,
    relit: Option<(ShadeKey, Arc<RgbaImage>)>,
    last_shade: u64,
    tick: u64,
    shown: Option<(Shown, Arc<RgbaImage>)>,
    /// `shown` is what the 3D view has; false: it still has to be sent.
    sent: bool,
    /// The 3D view shows something other than the overlay.
    showing_other: bool,
    stats: RelightStats,
}

impl Relight {
    /// Nothing computed yet; the relit texture comes from `source`.
    pub(super) fn new(source: Box<dyn RelitSource>) -> Self {
        Self {
            mode: ViewMode::Captured,
            split: 0.5,
            estimate_frames: 1,
            view_size: [512, 512],
            dragging_split: false,
            geometry: Vec::new(),
            labels_seen: None,
            labels_version: 0,
            detail: None,
            detail_serial: 0,
            detail_job: None,
            detail_failed: None,
            estimate: None,
            auto_tried: None,
            shadows: None,
            source_name: source.name(),
            source: Some(source),
            shade_job: None,
            relit: None,
            last_shade: 0,
            tick: 0,
            shown: None,
            sent: false,
            showing_other: false,
            stats: RelightStats::default(),
        }
    }

    fn geometry_for(&self, frame: usize) -> Option<Arc<FrameGeometry>> {
        self.geometry.iter().find(|g| g.frame == frame).cloned()
    }

    fn keep(&mut self, g: Arc<FrameGeometry>) {
        self.geometry.retain(|k| k.frame != g.frame);
        self.geometry.push(g);
        if self.geometry.len() > KEEP_FRAMES {
            self.geometry.remove(0);
        }
    }

    /// The estimate job, if one runs.
    pub(super) fn estimate_job(&self) -> Option<&Job<EstimateMsg>> {
        self.estimate.as_ref().map(|r| &r.job)
    }

    /// A detail map or relit texture is being computed.
    pub(super) fn busy(&self) -> bool {
        self.detail_job.is_some() || self.shade_job.is_some()
    }
}

/// Parameters per label value, as the shading and the filter read them:
/// the document's per material, the default elsewhere.
fn materials_of(doc: &Document) -> Vec<MaterialParams> {
    let mut m = vec![MaterialParams::default(); 256];
    for (&id, p) in &doc.data.relight.materials {
        m[id as usize] = *p;
    }
    m
}

/// The labelled frames an estimate reads: the shown frame, then up to
/// `n − 1` others spread evenly over the labelled frames.
fn estimate_frames(doc: &Document, n: usize) -> Vec<(usize, Arc<LabelMap>)> {
    let frame = doc.data.view.frame;
    let Some((first, _)) = doc.data.labels.get(&frame) else {
        return Vec::new();
    };
    let mut out = vec![(frame, first.clone())];
    let others: Vec<(usize, Arc<LabelMap>)> = doc
        .data
        .labels
        .iter()
        .filter(|(f, _)| **f != frame)
        .map(|(f, (m, _))| (*f, m.clone()))
        .collect();
    let extra = n.saturating_sub(1).min(others.len());
    out.extend((0..extra).map(|k| others[k * others.len() / extra].clone()));
    out
}

fn ptr_eq(a: &Option<Arc<LabelMap>>, b: &Option<Arc<LabelMap>>) -> bool {
    match (a, b) {
        (Some(a), Some(b)) => Arc::ptr_eq(a, b),
        (None, None) => true,
        _ => false,
    }
}

impl StudioApp {
    /// What the 3D view shows.
    #[must_use]
    pub fn view_mode(&self) -> ViewMode {
        self.open
            .as_ref()
            .map_or(ViewMode::Captured, |o| o.relight.mode)
    }

    /// Shows another view mode (as the 3D view's selector does).
    pub fn set_view_mode(&mut self, mode: ViewMode) {
        if let Some(o) = &mut self.open {
            o.relight.mode = mode;
        }
    }

    /// The wipe's split line, a fraction of the view's width.
    pub fn set_wipe_split(&mut self, split: f32) {
        if let Some(o) = &mut self.open {
            o.relight.split = split.clamp(0.0, 1.0);
        }
    }

    /// How many labelled frames the estimate reads (1: the shown one).
    pub fn set_estimate_frames(&mut self, n: usize) {
        if let Some(o) = &mut self.open {
            o.relight.estimate_frames = n.clamp(1, 16);
        }
    }

    /// The UV texture the 3D view textures the mesh with in the current
    /// mode (None until it has been computed).
    #[must_use]
    pub fn view_texture(&self) -> Option<Arc<RgbaImage>> {
        let o = self.open.as_ref()?;
        if o.relight.mode == ViewMode::Captured {
            return Some(Arc::new(o.overlay.clone()));
        }
        o.relight.shown.as_ref().map(|(_, img)| img.clone())
    }

    /// The relighting work done so far.
    #[must_use]
    pub fn relight_stats(&self) -> RelightStats {
        self.open
            .as_ref()
            .map(|o| o.relight.stats)
            .unwrap_or_default()
    }

    /// The detail map shown (k_D per texel) and the σ it was filtered with.
    #[must_use]
    pub fn detail_map(&self) -> Option<(Arc<Vec<Vec3>>, f32)> {
        let d = self.open.as_ref()?.relight.detail.as_ref()?;
        Some((d.detail.clone(), d.key.sigma))
    }

    /// A detail job is running.
    #[must_use]
    pub fn detail_running(&self) -> bool {
        self.open
            .as_ref()
            .is_some_and(|o| o.relight.detail_job.is_some())
    }

    /// An estimate is running.
    #[must_use]
    pub fn estimating(&self) -> bool {
        self.open
            .as_ref()
            .is_some_and(|o| o.relight.estimate.is_some())
    }

    /// A relit texture is being computed.
    #[must_use]
    pub fn shading(&self) -> bool {
        self.open
            .as_ref()
            .is_some_and(|o| o.relight.shade_job.is_some())
    }

    /// What the status bar says of the relighting: work in progress, and
    /// a scene without a capture light.
    pub(super) fn relight_note(&self) -> Option<String> {
        let o = self.open.as_ref()?;
        let r = &o.relight;
        if !r.mode.needs_detail() && r.estimate.is_none() {
            return None;
        }
        let mut parts: Vec<String> = Vec::new();
        if work::capture_light(&o.seq).is_none() {
            parts.push(
                "The scene names no capture light: detail maps keep the captured shading (not de-shaded)".into(),
            );
        }
        if r.detail_job.is_some() {
            parts.push("Filtering the detail map…".into());
        } else if o.doc.data.relight.capture.is_none()
            && r.estimate.is_none()
            && work::capture_light(&o.seq).is_some()
        {
            parts.push("The detail map needs an estimate: press Estimate".into());
        }
        if r.mode.needs_shading() {
            parts.push(format!(
                "{} on {}",
                if r.shade_job.is_some() {
                    "Relighting…"
                } else {
                    "Relit"
                },
                r.source_name
            ));
        }
        (!parts.is_empty()).then(|| parts.join(" · "))
    }

    /// Starts estimating the materials from the shown frame (and as many
    /// other labelled frames as asked for).
    pub(super) fn start_estimate(&mut self, auto: bool) {
        let Some(o) = &mut self.open else {
            return;
        };
        let r = &mut o.relight;
        if r.estimate.is_some() {
            return;
        }
        let frame = o.doc.data.view.frame;
        let frames = estimate_frames(&o.doc, r.estimate_frames);
        if frames.is_empty() {
            self.message = Some(format!(
                "Nothing to estimate from: frame {frame} has no labels yet. Paint or propagate them first."
            ));
            return;
        }
        let input = EstimateInput {
            seq: o.seq.clone(),
            size: o.doc.data.uv_size,
            frames,
            cached: r.geometry_for(frame),
            sigma: o.doc.data.relight.sigma,
        };
        match work::estimate(input, self.wake.clone()) {
            Ok(job) => {
                r.estimate = Some(EstimateRun { job, auto });
                r.stats.estimates += 1;
            }
            Err(e) => self.message = Some(format!("Could not start the estimate: {e}")),
        }
    }

    /// Asks the estimate to stop.
    pub(super) fn cancel_estimate(&mut self) {
        if let Some(run) = self.open.as_ref().and_then(|o| o.relight.estimate.as_ref()) {
            run.job.cancel();
        }
    }

    /// Takes what the relighting jobs reported; a detail map lands only
    /// when it is what the document asks for now.
    fn poll_relight(&mut self) {
        let Some(o) = &mut self.open else {
            return;
        };
        let want = detail_key(o);
        let r = &mut o.relight;
        if let Some(run) = &r.estimate {
            let (msgs, ended) = run.job.poll();
            let auto = run.auto;
            for m in msgs {
                match m {
                    EstimateMsg::Geometry(g) => r.keep(g),
                    EstimateMsg::Done(result, line) => {
                        self.queue.push(Command::ApplyEstimate(result).into());
                        self.message = Some(if auto {
                            format!("{line}; the detail map needs them (Undo takes them back)")
                        } else {
                            line
                        });
                    }
                    EstimateMsg::Failed(e) => {
                        self.message = Some(format!("The estimate failed: {e}"));
                    }
                    EstimateMsg::Cancelled => {
                        self.message = Some("Estimate cancelled; nothing changed.".into());
                    }
                }
            }
            if ended {
                r.estimate = None;
            }
        }
        if let Some((_, job)) = &r.detail_job {
            let (msgs, ended) = job.poll();
            for m in msgs {
                match m {
                    DetailMsg::Geometry(g) => r.keep(g),
                    DetailMsg::Done(mut d) => {
                        if d.key == want {
                            r.detail_serial += 1;
                            d.serial = r.detail_serial;
                            r.detail = Some(d);
                            r.stats.details_landed += 1;
                        } else {
                            r.stats.details_dropped += 1;
                        }
                    }
                    DetailMsg::Failed(key, e) => {
                        if key == want {
                            self.message = Some(format!("The detail map failed: {e}"));
                            r.detail_failed = Some(key);
                        }
                    }
                }
            }
            if ended {
                r.detail_job = None;
            }
        }
        if let Some(job) = &r.shade_job {
            let (msgs, ended) = job.poll();
            for s in msgs {
                r.source = Some(s.source);
                if s.built_shadows {
                    r.stats.shadow_builds += 1;
                }
                r.shadows = Some(s.shadows);
                match s.image {
                    // A texture of another frame would dress this one's mesh.
                    Ok(img) if s.key.frame == o.doc.data.view.frame => {
                        r.stats.shades += 1;
                        r.relit = Some((s.key, img));
                    }
                    Ok(_) => {}
                    Err(e) => self.message = Some(format!("Relighting failed: {e}")),
                }
            }
            if ended {
                r.shade_job = None;
            }
        }
    }

    /// Starts what the view mode needs and is not current, and hands the
    /// mode's texture to the 3D view. Returns true when work was held back
    /// (a view change waiting for its turn): the UI should come back.
    pub(super) fn refresh_relight(&mut self) -> bool {
        let eye = self.orbit.eye();
        let Some(o) = &mut self.open else {
            return false;
        };
        let r = &mut o.relight;
        r.tick += 1;
        let frame = o.doc.data.view.frame;
        let current = o.doc.data.labels.get(&frame).map(|(m, _)| m.clone());
        if !r
            .labels_seen
            .as_ref()
            .is_some_and(|(f, m)| *f == frame && ptr_eq(m, &current))
        {
            r.labels_version += 1;
            r.labels_seen = Some((frame, current));
        }
        let mode = r.mode;
        // After the labels' version is known: results are judged by what
        // the document asks for now, edits of this frame included.
        self.poll_relight();
        let Some(o) = &mut self.open else {
            return false;
        };
        let mut again = false;
        if mode.needs_detail() {
            let start_estimate = want_detail(o, &self.wake, &mut self.message);
            if start_estimate {
                self.start_estimate(true);
            }
        }
        let Some(o) = &mut self.open else {
            return false;
        };
        if mode.needs_shading() {
            again = want_shading(o, eye, &self.wake, &mut self.message);
        }
        let cam = self
            .orbit
            .camera(o.relight.view_size[0], o.relight.view_size[1]);
        compose(o, cam.as_ref(), eye);
        self.hand_to_view();
        again
    }

    /// Sends the mode's texture to the 3D view when it changed; back in
    /// captured mode, the overlay again.
    fn hand_to_view(&mut self) {
        let Some(o) = &mut self.open else {
            return;
        };
        let r = &mut o.relight;
        let Ok(mut p) = self.pending3d.lock() else {
            return;
        };
        if r.mode == ViewMode::Played {
            // The mesh's texture is not drawn meanwhile and the overlay's
            // edits are not sent: it is sent whole on the way back.
            r.showing_other = true;
            return;
        }
        if r.mode == ViewMode::Captured {
            if std::mem::take(&mut r.showing_other) {
                p.patches.clear();
                p.overlay = Some(Arc::new(o.overlay.clone()));
            }
            return;
        }
        if let Some((_, img)) = &r.shown
            && !r.sent
        {
            p.patches.clear();
            p.overlay = Some(img.clone());
            r.sent = true;
            r.showing_other = true;
        }
    }
}

/// The detail map the document asks for now.
fn detail_key(o: &Open) -> DetailKey {
    let has_light = work::capture_light(&o.seq).is_some();
    DetailKey {
        frame: o.doc.data.view.frame,
        labels: o.relight.labels_version,
        sigma: o.doc.data.relight.sigma,
        capture: if has_light {
            o.doc.data.relight.capture.clone()
        } else {
            None
        },
    }
}

/// Starts the detail job the shown frame needs, if any. Returns true when
/// an estimate has to come first.
fn want_detail(o: &mut Open, wake: &super::jobs::Wake, message: &mut Option<String>) -> bool {
    let want = detail_key(o);
    let r = &mut o.relight;
    let frame = o.doc.data.view.frame;
    let has_light = work::capture_light(&o.seq).is_some();
    let capture = o.doc.data.relight.capture.clone();
    if r.detail.as_ref().is_some_and(|d| d.key == want) || r.detail_failed.as_ref() == Some(&want) {
        return false;
    }
    if let Some((k, job)) = &r.detail_job {
        // One at a time: a stale one is asked to stop, and the latest
        // request starts when it has.
        if *k != want {
            job.cancel();
        }
        return false;
    }
    if has_light && capture.is_none() {
        // The albedo is de-shaded with the estimate's strengths and i_s.
        if r.estimate.is_none() && r.auto_tried != Some((frame, r.labels_version)) {
            r.auto_tried = Some((frame, r.labels_version));
            return true;
        }
        return false;
    }
    let labels = o
        .doc
        .data
        .labels
        .get(&frame)
        .map(|(m, _)| m.clone())
        .unwrap_or_else(|| Arc::new(LabelMap::new(o.doc.data.uv_size, o.doc.data.uv_size)));
    let input = DetailInput {
        key: want.clone(),
        seq: o.seq.clone(),
        size: o.doc.data.uv_size,
        geometry: r.geometry_for(frame),
        labels,
        materials: materials_of(&o.doc),
    };
    match work::detail(input, wake.clone()) {
        Ok(job) => {
            r.detail_job = Some((want, job));
            r.stats.detail_runs += 1;
        }
        Err(e) => *message = Some(format!("Could not start the detail map: {e}")),
    }
    false
}

/// Starts shading the shown frame when what it shows is out of date.
/// Returns true when a view change is waiting for its turn.
fn want_shading(
    o: &mut Open,
    eye: Vec3,
    wake: &super::jobs::Wake,
    message: &mut Option<String>,
) -> bool {
    let r = &mut o.relight;
    let frame = o.doc.data.view.frame;
    let (Some(g), Some(d)) = (
        r.geometry_for(frame),
        r.detail.as_ref().filter(|d| d.key.frame == frame),
    ) else {
        return false;
    };
    let materials = materials_of(&o.doc);
    let follows_eye = g.has_open || materials.iter().any(|m| m.is > 0.0);
    let want = ShadeKey {
        frame,
        detail: d.serial,
        materials,
        lighting: o.doc.data.relight.lighting.clone(),
        eye: follows_eye.then_some(eye),
    };
    if r.relit.as_ref().is_some_and(|(k, _)| *k == want) || r.shade_job.is_some() {
        return false;
    }
    let only_eye = r.relit.as_ref().is_some_and(|(k, _)| {
        ShadeKey {
            eye: want.eye,
            ..k.clone()
        } == want
    });
    if only_eye && r.tick < r.last_shade + EYE_EVERY {
        return true;
    }
    let Some(source) = r.source.take() else {
        return false;
    };
    let input = ShadeInput {
        key: want,
        eye,
        geometry: g,
        detail: d.detail.clone(),
        labels: d.labels.clone(),
        shadows: r.shadows.clone(),
        source,
    };
    match work::shade(input, wake.clone()) {
        Ok(job) => {
            r.shade_job = Some(job);
            r.last_shade = r.tick;
        }
        Err(e) => *message = Some(format!("Could not start relighting: {e}")),
    }
    false
}

/// Makes the mode's texture when what it is made from changed.
fn compose(o: &mut Open, cam: Option<&fvv_core::camera::Camera>, eye: Vec3) {
    let r = &mut o.relight;
    let frame = o.doc.data.view.frame;
    let guide = o.tops.get(frame).and_then(Option::as_ref);
    let relit_id = |r: &Relight| r.relit.as_ref().map(|(_, img)| Arc::as_ptr(img) as usize);
    let key = match r.mode {
        ViewMode::Captured | ViewMode::Played => return,
        ViewMode::Materials => Some(Shown::Materials {
            frame,
            labels: r.labels_version,
            colours: o.doc.data.materials.iter().map(|m| m.colour).collect(),
            guide: guide.is_some(),
        }),
        ViewMode::Detail => r
            .detail
            .as_ref()
            .filter(|d| d.key.frame == frame)
            .map(|d| Shown::Detail(d.serial)),
        ViewMode::Relit => relit_id(r).map(Shown::Relit),
        ViewMode::Wipe => relit_id(r).map(|relit| Shown::Wipe {
            relit,
            guide: guide.is_some(),
            eye,
            size: r.view_size,
            split: r.split,
        }),
    };
    let Some(key) = key else {
        return;
    };
    if r.shown.as_ref().is_some_and(|(k, _)| *k == key) {
        return;
    }
    let img = match &key {
        Shown::Materials { .. } => {
            let empty = LabelMap::new(o.doc.data.uv_size, o.doc.data.uv_size);
            let labels = o.doc.current_labels().unwrap_or(&empty);
            Arc::new(texture::material_map(
                labels,
                &o.doc.palette().0,
                guide.map(|g| &**g),
            ))
        }
        Shown::Detail(_) => {
            let Some(d) = &r.detail else { return };
            Arc::new(texture::detail_map(
                &d.detail,
                &d.labels,
                o.doc.data.uv_size,
            ))
        }
        Shown::Relit(_) => {
            let Some((_, img)) = &r.relit else { return };
            img.clone()
        }
        Shown::Wipe { .. } => {
            let (Some((_, relit)), Some(g), Some(cam), Some(guide)) =
                (&r.relit, r.geometry_for(frame), cam, guide)
            else {
                return;
            };
            Arc::new(texture::wipe(relit, guide, &g.surface, cam, r.split))
        }
    };
    r.shown = Some((key, img));
    r.sent = false;
}
