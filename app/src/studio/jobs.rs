//! Long jobs of the studio on named worker threads: building the top
//! texture layer of every frame, propagating keyframe labels, and
//! autosaving. Each reports progress through atomics, can be cancelled,
//! and hands results back over a channel that the UI drains once per
//! frame, so the UI never blocks.

use std::collections::{BTreeMap, VecDeque};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use image::RgbaImage;

use fvv_core::camera::Camera;
use fvv_core::flow::Preset;
use fvv_core::labels::LabelMap;
use fvv_core::layer_files::{self, LayersManifest};
use fvv_core::layers::{LayerParams, UvAtlas, build_layers};
use fvv_core::metrics::label_scores;
use fvv_core::paint::{Rect, compose_overlay};
use fvv_core::project::{ProjectData, Slot};
use fvv_core::propagate::{FrameResult, PropagateError, PropagateParams, propagate};
use fvv_core::scene::Scene;

/// A message from the layer job.
pub enum LayerMsg {
    /// The top layer of a frame.
    Frame(usize, Arc<RgbaImage>),
    /// The job failed; the text says why.
    Failed(String),
    /// Every frame is done (or the job was cancelled).
    Finished,
}

/// The background build of the top layers.
pub struct LayerJob {
    /// Frames finished.
    pub done: Arc<AtomicUsize>,
    /// Frames in all.
    pub total: usize,
    cancel: Arc<AtomicBool>,
    rx: Receiver<LayerMsg>,
    handle: Option<JoinHandle<()>>,
}

impl LayerJob {
    /// Starts building (or loading from the cache in `cache_dir`) the top
    /// layer of every frame, `first` frame first.
    pub fn start(
        scene: Arc<Scene>,
        uv_size: u32,
        cache_dir: PathBuf,
        first: usize,
    ) -> std::io::Result<Self> {
        let done = Arc::new(AtomicUsize::new(0));
        let cancel = Arc::new(AtomicBool::new(false));
        let (tx, rx) = channel();
        let total = scene.frames();
        let (d, c) = (done.clone(), cancel.clone());
        let handle = std::thread::Builder::new()
            .name("fvv-layers".into())
            .spawn(move || {
                if let Err(e) = run(&scene, uv_size, &cache_dir, first, &d, &c, &tx) {
                    let _ = tx.send(LayerMsg::Failed(e));
                }
                let _ = tx.send(LayerMsg::Finished);
            })?;
        Ok(Self {
            done,
            total,
            cancel,
            rx,
            handle: Some(handle),
        })
    }

    /// Asks the job to stop after the current frame.
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    /// Messages since the last call.
    pub fn poll(&self) -> Vec<LayerMsg> {
        self.rx.try_iter().collect()
    }
}

impl Drop for LayerJob {
    fn drop(&mut self) {
        self.cancel();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

fn run(
    scene: &Scene,
    uv_size: u32,
    cache: &Path,
    first: usize,
    done: &AtomicUsize,
    cancel: &AtomicBool,
    tx: &Sender<LayerMsg>,
) -> Result<(), String> {
    let cams: Vec<Camera> = scene
        .capture
        .iter()
        .map(|&i| scene.cameras[i].clone())
        .collect();
    let names: Vec<String> = cams.iter().map(|c| c.name.clone()).collect();
    let cached = valid_cache(cache, uv_size, &names);
    let mut manifest = cached.clone().unwrap_or(LayersManifest {
        format: layer_files::FORMAT.into(),
        version: layer_files::VERSION,
        scene: scene.root.display().to_string(),
        layers: 1,
        uv_size,
        cameras: names,
        frames: Vec::new(),
    });
    let atlas = UvAtlas::new(&scene.topology, uv_size, 8).map_err(|e| e.to_string())?;
    let params = LayerParams {
        layers: 1,
        ..LayerParams::default()
    };
    let n = scene.frames();
    let order = (first.min(n.saturating_sub(1))..n).chain(0..first.min(n));
    for f in order {
        if cancel.load(Ordering::Relaxed) {
            break;
        }
        let top = match &cached {
            Some(m) if m.frames.contains(&f) => layer_files::read_stack(cache, f, m)
                .ok()
                .and_then(|s| s.layers.into_iter().next()),
            _ => None,
        };
        let top = match top {
            Some(t) => t,
            None => {
                let positions = scene.load_positions(f).map_err(|e| e.to_string())?;
                let images = scene
                    .capture
                    .iter()
                    .map(|&c| scene.load_image(c, f))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| e.to_string())?;
                let stack =
                    build_layers(&atlas, &scene.topology, &positions, &cams, &images, &params)
                        .map_err(|e| e.to_string())?;
                // The cache is a convenience: failing to write it is not an error.
                if layer_files::write_stack(cache, f, &stack).is_ok()
                    && !manifest.frames.contains(&f)
                {
                    manifest.frames.push(f);
                    manifest.frames.sort_unstable();
                    let _ = layer_files::write_manifest(cache, &manifest);
                }
                stack.layers.into_iter().next().ok_or("empty layer stack")?
            }
        };
        done.fetch_add(1, Ordering::Relaxed);
        if tx.send(LayerMsg::Frame(f, Arc::new(top))).is_err() {
            break;
        }
    }
    Ok(())
}

/// The layer cache's manifest when it fits: a cache is valid for the same
/// cameras and size, and the frames it lists are reused.
fn valid_cache(cache: &Path, uv_size: u32, cameras: &[String]) -> Option<LayersManifest> {
    layer_files::read_manifest(cache)
        .ok()
        .filter(|m| m.uv_size == uv_size && m.cameras == cameras && m.layers >= 1)
}

/// Longest side of the live preview of a propagation run, pixels.
pub const PREVIEW_SIZE: u32 = 160;

/// What a propagation run starts from: a snapshot of the document, so the
/// artist can go on working while it runs.
pub struct PropagateRequest {
    /// The scene.
    pub scene: Arc<Scene>,
    /// Side of the label maps.
    pub uv_size: u32,
    /// The frames to produce.
    pub range: Range<usize>,
    /// Keyframe labels (frame → labels).
    pub keyframes: Arc<BTreeMap<usize, LabelMap>>,
    /// Speed against accuracy.
    pub preset: Preset,
    /// Top layers the studio has already built (index = frame); the job
    /// reads the rest from the layer cache or builds them.
    pub tops: Vec<Option<Arc<RgbaImage>>>,
    /// The layer job's cache folder (only read here).
    pub cache_dir: PathBuf,
    /// Material colours and visibility of the preview.
    pub palette: ([[u8; 3]; 256], [bool; 256]),
    /// Overlay opacity of the preview.
    pub opacity: f32,
}

/// One frame finished by a propagation run.
pub struct PropagatedMsg {
    /// The frame.
    pub frame: usize,
    /// Propagation's confidence in it, 0..=1 (1 on keyframes).
    pub confidence: f32,
    /// mIoU against the scene's ground truth, when it has one.
    pub iou: Option<f32>,
    /// The frame's top layer with the new labels over it, at most
    /// [`PREVIEW_SIZE`] on a side.
    pub preview: RgbaImage,
}

/// How a propagation run ended.
pub enum PropagateOutcome {
    /// The results of `range`, in order.
    Done(Vec<FrameResult>),
    /// Stopped by the artist.
    Cancelled,
    /// Failed; the text says why.
    Failed(String),
}

/// A message from the propagation job.
pub enum PropagateMsg {
    /// A frame is final.
    Frame(PropagatedMsg),
    /// The run ended (always the last message).
    Finished(PropagateOutcome),
}

/// A propagation run on a worker thread.
pub struct PropagateJob {
    /// Frames finished.
    pub done: Arc<AtomicUsize>,
    /// Frames in all.
    pub total: usize,
    /// The frames it produces.
    pub range: Range<usize>,
    cancel: Arc<AtomicBool>,
    rx: Receiver<PropagateMsg>,
    handle: Option<JoinHandle<()>>,
}

impl PropagateJob {
    /// Starts propagating `req.keyframes` over `req.range`.
    pub fn start(req: PropagateRequest) -> std::io::Result<Self> {
        let done = Arc::new(AtomicUsize::new(0));
        let cancel = Arc::new(AtomicBool::new(false));
        let (tx, rx) = channel();
        let range = req.range.clone();
        let (d, c) = (done.clone(), cancel.clone());
        let handle = std::thread::Builder::new()
            .name("fvv-propagate".into())
            .spawn(move || {
                let outcome = match run_propagation(&req, &d, &c, &tx) {
                    Ok(results) => PropagateOutcome::Done(results),
                    Err(PropagateError::Cancelled) => PropagateOutcome::Cancelled,
                    Err(e) => PropagateOutcome::Failed(e.to_string()),
                };
                let _ = tx.send(PropagateMsg::Finished(outcome));
            })?;
        Ok(Self {
            done,
            total: range.len(),
            range,
            cancel,
            rx,
            handle: Some(handle),
        })
    }

    /// Asks the job to stop before the next frame.
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    /// Messages since the last call.
    pub fn poll(&self) -> Vec<PropagateMsg> {
        self.rx.try_iter().collect()
    }
}

impl Drop for PropagateJob {
    fn drop(&mut self) {
        // Cancel is checked before every frame, so this waits for one frame at most.
        self.cancel();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

fn run_propagation(
    req: &PropagateRequest,
    done: &AtomicUsize,
    cancel: &AtomicBool,
    tx: &Sender<PropagateMsg>,
) -> Result<Vec<FrameResult>, PropagateError> {
    let scene = &req.scene;
    let size = req.uv_size;
    let setup = |message: String| PropagateError::Frame {
        frame: req.range.start,
        message,
    };
    let charts = crate::propagate::charts(scene, size, size).map_err(setup)?;
    let names: Vec<String> = charts.cams.iter().map(|c| c.name.clone()).collect();
    let cache = valid_cache(&req.cache_dir, size, &names);
    // The last few layers the run loaded, for the previews: every frame's
    // result is final right after its own layer was loaded.
    let recent: Mutex<VecDeque<(usize, Arc<RgbaImage>)>> = Mutex::new(VecDeque::new());
    let top = |f: usize| -> Result<RgbaImage, String> {
        let built = req.tops.get(f).cloned().flatten();
        let cached = || {
            let m = cache.as_ref().filter(|m| m.frames.contains(&f))?;
            let stack = layer_files::read_stack(&req.cache_dir, f, m).ok()?;
            stack.layers.into_iter().next().map(Arc::new)
        };
        let img = match built.or_else(cached) {
            Some(t) => t,
            None => Arc::new(crate::propagate::top_layer(
                scene,
                &charts.atlas,
                &charts.cams,
                f,
            )?),
        };
        if let Ok(mut r) = recent.lock() {
            r.push_back((f, img.clone()));
            if r.len() > 3 {
                r.pop_front();
            }
        }
        Ok((*img).clone())
    };
    let on_frame = |f: usize, r: &FrameResult| {
        done.fetch_add(1, Ordering::Relaxed);
        let guide = recent
            .lock()
            .ok()
            .and_then(|q| {
                q.iter()
                    .rev()
                    .find(|(g, _)| *g == f)
                    .map(|(_, t)| t.clone())
            })
            .or_else(|| req.tops.get(f).cloned().flatten());
        let _ = tx.send(PropagateMsg::Frame(PropagatedMsg {
            frame: f,
            confidence: r.confidence,
            iou: truth_iou(scene, f, &r.labels),
            preview: preview(guide.as_deref(), &r.labels, &req.palette, req.opacity),
        }));
    };
    propagate(
        scene.frames(),
        req.range.clone(),
        &top,
        &charts.covered,
        &charts.seams,
        &req.keyframes,
        &PropagateParams::preset(req.preset),
        &on_frame,
        cancel,
    )
}

/// mIoU of `labels` against the scene's ground truth for frame `f`, when
/// the scene has one (brought to the labels' size by nearest sampling,
/// which keeps ids intact).
fn truth_iou(scene: &Scene, f: usize, labels: &LabelMap) -> Option<f32> {
    let truth = scene.load_labels(f).ok()??;
    let truth = resample_nearest(&truth, labels.width, labels.height);
    label_scores(labels, &truth, 2).ok().map(|s| s.miou as f32)
}

/// A label map at another size, nearest texel.
fn resample_nearest(m: &LabelMap, w: u32, h: u32) -> LabelMap {
    if m.width == w && m.height == h {
        return m.clone();
    }
    let mut out = LabelMap::new(w, h);
    if m.width == 0 || m.height == 0 {
        return out;
    }
    for y in 0..h {
        let sy = (u64::from(y) * u64::from(m.height) / u64::from(h)) as usize;
        for x in 0..w {
            let sx = (u64::from(x) * u64::from(m.width) / u64::from(w)) as usize;
            out.ids[(y * w + x) as usize] = m.ids[sy * m.width as usize + sx];
        }
    }
    out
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

/// Writes the recovery copy of a project on a worker thread; the result
/// (the revision saved, or the error) arrives on the returned channel.
pub fn autosave(
    dir: PathBuf,
    data: ProjectData,
    revision: u64,
) -> std::io::Result<Receiver<Result<u64, String>>> {
    let (tx, rx) = channel();
    std::thread::Builder::new()
        .name("fvv-autosave".into())
        .spawn(move || {
            let r = fvv_core::project::save(&dir, &data, Slot::Recovery)
                .map(|()| revision)
                .map_err(|e| e.to_string());
            let _ = tx.send(r);
        })?;
    Ok(rx)
}
