//! Long jobs of the studio on named worker threads: building the top
//! texture layer of every frame, and autosaving. Each reports progress
//! through atomics, can be cancelled, and hands results back over a
//! channel that the UI drains once per frame, so the UI never blocks.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use image::RgbaImage;

use fvv_core::camera::Camera;
use fvv_core::layer_files::{self, LayersManifest};
use fvv_core::layers::{LayerParams, UvAtlas, build_layers};
use fvv_core::project::{ProjectData, Slot};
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
    // A cache is valid for the same cameras and size; frames present are reused.
    let cached = layer_files::read_manifest(cache)
        .ok()
        .filter(|m| m.uv_size == uv_size && m.cameras == names && m.layers >= 1);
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
