//! Streaming a package's frames from storage with bounded memory: a
//! loading thread reads frames ahead of playback into a ring of a few
//! frames (reading, checking and inflating chunks, and decoding the layer
//! colour where the device cannot sample its format), and the player takes
//! them in play order, dropping what playback has passed. A request for a
//! frame the loader reaches within a ring's worth of frames waits for it;
//! any other (a seek) restarts loading there.

use std::collections::VecDeque;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use glam::Vec3;
use thiserror::Error;

use fvv_package::codec::mesh::MeshTopology;
use fvv_package::{ChunkKind, Manifest, Package, PackageError, TextureFormat};

use crate::formats::{Upload, decode_rgba8};
use crate::relit_player::{RelitContext, RelitData, read_relit};

/// Why a stream could not open or a frame could not be read.
#[derive(Debug, Error, Clone)]
pub enum StreamError {
    /// The package was refused or a chunk could not be read.
    #[error("{0}")]
    Package(String),
    /// The package holds no layered mode, or its layers are not one
    /// colour format.
    #[error("{0}")]
    Unsupported(String),
    /// A frame beyond the package's count was asked for.
    #[error("frame {frame} of a package of {count}")]
    NoSuchFrame {
        /// Frame asked for.
        frame: u32,
        /// Frames in the package.
        count: u32,
    },
    /// The loading thread is gone.
    #[error("the loading thread stopped")]
    Stopped,
}

impl From<PackageError> for StreamError {
    fn from(e: PackageError) -> Self {
        Self::Package(e.to_string())
    }
}

/// Parameters of a [`FrameStream`].
#[derive(Debug, Clone, PartialEq)]
pub struct StreamParams {
    /// Frames held ahead of playback (the ring's size), at least 1.
    pub ring: usize,
    /// How layer colour reaches the GPU (see [`crate::formats`]).
    pub upload: Upload,
    /// Load the relit mode's maps (and prepare the surface and shadows)
    /// instead of the layers.
    pub relit: bool,
}

impl Default for StreamParams {
    fn default() -> Self {
        Self {
            ring: 4,
            upload: Upload::Decoded,
            relit: false,
        }
    }
}

/// One layer of a loaded frame.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedLayer {
    /// Base-level colour in the upload format (the package's, or RGBA8).
    pub colour: Vec<u8>,
    /// Camera index per texel.
    pub camera_map: Vec<u8>,
}

/// A frame read (and decoded where needed) by the loading thread.
#[derive(Debug, Clone)]
pub struct LoadedFrame {
    /// Package frame index.
    pub index: u32,
    /// Dequantised position per package vertex.
    pub positions: Vec<Vec3>,
    /// Decoded normal per package vertex.
    pub normals: Vec<Vec3>,
    /// The λ layers (none when streaming the relit mode).
    pub layers: Vec<LoadedLayer>,
    /// The relit mode's maps, surface and shadows (when streaming it).
    pub relit: Option<RelitData>,
    /// Bytes read from the file for this frame.
    pub bytes_read: u64,
    /// Milliseconds the loading thread spent reading and decoding it.
    pub load_ms: f64,
}

impl LoadedFrame {
    /// Bytes this frame holds in memory.
    #[must_use]
    pub fn resident_bytes(&self) -> usize {
        let vec3 = std::mem::size_of::<Vec3>();
        let v = vec3 * (self.positions.len() + self.normals.len());
        let relit = self.relit.as_ref().map_or(0, |r| {
            r.labels.len()
                + vec3 * (r.detail.len() + r.positions.len())
                + (2 * vec3 + 1) * r.surface.len()
                + r.shadows
                    .iter()
                    .map(|m| std::mem::size_of_val(m.heights()))
                    .sum::<usize>()
        });
        v + relit
            + self
                .layers
                .iter()
                .map(|l| l.colour.len() + l.camera_map.len())
                .sum::<usize>()
    }
}

/// What a package holds once, read when the stream opens.
#[derive(Debug, Clone)]
pub struct PackageInfo {
    /// The manifest.
    pub manifest: Manifest,
    /// Topology and UVs.
    pub mesh: MeshTopology,
    /// Colour format of the layers as stored (of the detail map, or
    /// `R8Uint`, for a relit stream).
    pub format: TextureFormat,
    /// What relighting needs once (a relit stream).
    pub relit: Option<Arc<RelitContext>>,
}

#[derive(Debug)]
struct State {
    ring: VecDeque<Arc<LoadedFrame>>,
    /// The frame the loader reads next.
    next: u32,
    /// The frame it is reading now.
    loading: Option<u32>,
    /// Bumped by a seek: a load begun before it is thrown away.
    generation: u64,
    stop: bool,
    error: Option<StreamError>,
}

type Shared = Arc<(Mutex<State>, Condvar)>;

fn lock(shared: &Shared) -> MutexGuard<'_, State> {
    // A panic on the loading thread cannot leave the ring half-updated
    // (each change is one push or clear), so a poisoned lock is still usable.
    shared
        .0
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Frames of a package loaded ahead on a thread.
#[derive(Debug)]
pub struct FrameStream {
    shared: Shared,
    count: u32,
    ring: usize,
    thread: Option<JoinHandle<()>>,
}

impl FrameStream {
    /// Opens `path` (checking header, footer and manifest), reads the mesh
    /// and starts loading from frame 0.
    pub fn open(path: &Path, params: &StreamParams) -> Result<(PackageInfo, Self), StreamError> {
        let mut package = Package::open(path)?;
        let manifest = package.manifest().clone();
        let (mode, kind) = if params.relit {
            (manifest.modes.relit, ChunkKind::DetailMap)
        } else {
            (manifest.modes.layered, ChunkKind::LayerTexture)
        };
        if !mode {
            return Err(StreamError::Unsupported(format!(
                "{} holds no {} mode",
                path.display(),
                if params.relit { "relit" } else { "layered" }
            )));
        }
        let mut formats = manifest
            .chunks
            .iter()
            .filter(|c| c.kind == kind)
            .filter_map(|c| c.texture.map(|t| t.format));
        let format = match formats.next() {
            Some(f) => f,
            // A relit package whose materials all have ρ = 0 has no detail maps.
            None if params.relit => TextureFormat::R8Uint,
            None => {
                return Err(StreamError::Unsupported(format!(
                    "{} holds no layer textures",
                    path.display()
                )));
            }
        };
        if formats.any(|f| f != format) {
            return Err(StreamError::Unsupported(
                "textures in more than one colour format".into(),
            ));
        }
        let mesh = package.read_mesh()?;
        let relit = if params.relit {
            let first = package.read_positions(0)?;
            Some(Arc::new(RelitContext::new(&manifest, &mesh, &first)?))
        } else {
            None
        };
        let info = PackageInfo {
            manifest,
            mesh,
            format,
            relit,
        };
        let shared: Shared = Arc::new((
            Mutex::new(State {
                ring: VecDeque::new(),
                next: 0,
                loading: None,
                generation: 0,
                stop: false,
                error: None,
            }),
            Condvar::new(),
        ));
        let count = info.manifest.frame_count;
        let ring = params.ring.max(1);
        let upload = params.upload;
        let thread_shared = Arc::clone(&shared);
        let ctx = info.relit.clone();
        let thread = std::thread::Builder::new()
            .name("fvv-stream".into())
            .spawn(move || load_loop(package, &thread_shared, ring, count, upload, ctx.as_deref()))
            .map_err(|e| StreamError::Package(format!("starting the loading thread: {e}")))?;
        Ok((
            info,
            Self {
                shared,
                count,
                ring,
                thread: Some(thread),
            },
        ))
    }

    /// Frames in the package.
    #[must_use]
    pub fn frame_count(&self) -> u32 {
        self.count
    }

    /// Frames loaded and waiting in the ring.
    #[must_use]
    pub fn resident(&self) -> usize {
        lock(&self.shared).ring.len()
    }

    /// Bytes the ring holds.
    #[must_use]
    pub fn resident_bytes(&self) -> usize {
        lock(&self.shared)
            .ring
            .iter()
            .map(|f| f.resident_bytes())
            .sum()
    }

    /// Frame `frame`, waiting at most `wait` for it to load. Frames before
    /// it in the ring are dropped (playback has passed them); where the
    /// loader will not reach it within a ring's worth of frames (a seek),
    /// loading restarts there. Returns None when it is not loaded in time.
    pub fn get(&self, frame: u32, wait: Duration) -> Result<Option<Arc<LoadedFrame>>, StreamError> {
        if frame >= self.count {
            return Err(StreamError::NoSuchFrame {
                frame,
                count: self.count,
            });
        }
        let deadline = Instant::now() + wait;
        let mut s = lock(&self.shared);
        // How far the loader's reading order is from `frame`: the frame in
        // flight (else the next it takes) is 0, the one after it 1, …
        let from = s.loading.unwrap_or(s.next);
        let ahead = (frame + self.count - from) % self.count;
        if !s.ring.iter().any(|f| f.index == frame) && ahead as usize >= self.ring {
            // A seek: the loader would not reach it within a ring's worth
            // of frames.
            s.ring.clear();
            s.next = frame;
            s.generation += 1;
            self.shared.1.notify_all();
        }
        loop {
            // The ring holds frames in loading order up to `frame`: any
            // before it are behind playback (and hold the loader back).
            while let Some(f) = s.ring.front() {
                if f.index == frame {
                    return Ok(Some(Arc::clone(f)));
                }
                s.ring.pop_front();
                self.shared.1.notify_all();
            }
            if let Some(e) = &s.error {
                return Err(e.clone());
            }
            if s.stop {
                return Err(StreamError::Stopped);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            s = self
                .shared
                .1
                .wait_timeout(s, deadline - now)
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .0;
        }
    }
}

impl Drop for FrameStream {
    fn drop(&mut self) {
        lock(&self.shared).stop = true;
        self.shared.1.notify_all();
        if let Some(t) = self.thread.take() {
            // The loader exits at its next check; a panic there is already reported.
            let _ = t.join();
        }
    }
}

fn load_loop(
    mut package: Package<BufReader<File>>,
    shared: &Shared,
    ring: usize,
    count: u32,
    upload: Upload,
    relit: Option<&RelitContext>,
) {
    loop {
        let (frame, generation) = {
            let mut s = lock(shared);
            while !s.stop && (s.ring.len() >= ring || s.error.is_some()) {
                s = shared
                    .1
                    .wait(s)
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
            }
            if s.stop {
                return;
            }
            let f = s.next;
            s.loading = Some(f);
            // Playback loops: after the last frame comes the first.
            s.next = (f + 1) % count;
            (f, s.generation)
        };
        let loaded = match relit {
            None => read_frame(&mut package, frame, upload),
            Some(ctx) => read_relit_frame(&mut package, frame, ctx),
        };
        let mut s = lock(shared);
        s.loading = None;
        if s.generation == generation {
            match loaded {
                Ok(f) => s.ring.push_back(Arc::new(f)),
                Err(e) => s.error = Some(e),
            }
        }
        shared.1.notify_all();
    }
}

/// Reads package frame `frame` of a relit stream: geometry, maps, the
/// surface over the atlas and a shadow map per light.
pub fn read_relit_frame(
    package: &mut Package<BufReader<File>>,
    frame: u32,
    ctx: &RelitContext,
) -> Result<LoadedFrame, StreamError> {
    let start = Instant::now();
    let bytes_read: u64 = package
        .frame_chunks(frame)
        .map(|i| package.manifest().chunks[i].size)
        .sum();
    let positions = package.read_positions(frame)?;
    let normals = package.read_normals(frame)?;
    let relit = read_relit(package, frame, &positions, ctx)?;
    Ok(LoadedFrame {
        index: frame,
        positions,
        normals,
        layers: Vec::new(),
        relit: Some(relit),
        bytes_read,
        load_ms: start.elapsed().as_secs_f64() * 1e3,
    })
}

/// Reads, checks and decodes package frame `frame`.
pub fn read_frame(
    package: &mut Package<BufReader<File>>,
    frame: u32,
    upload: Upload,
) -> Result<LoadedFrame, StreamError> {
    let start = Instant::now();
    let mut bytes_read: u64 = package
        .frame_chunks(frame)
        .map(|i| package.manifest().chunks[i].size)
        .sum();
    let positions = package.read_positions(frame)?;
    let normals = package.read_normals(frame)?;
    let m = package.manifest();
    let size = m.texture_size;
    let layer_count = m.layers;
    let mut read = Vec::with_capacity(layer_count as usize);
    for l in 0..layer_count {
        let missing = |kind| PackageError::MissingChunk {
            kind,
            frame: Some(frame),
            layer: Some(l),
        };
        let ti = package
            .lookup(ChunkKind::LayerTexture, frame, Some(l))
            .ok_or_else(|| missing(ChunkKind::LayerTexture))?;
        let mi = package
            .lookup(ChunkKind::CameraMapDeflate, frame, Some(l))
            .ok_or_else(|| missing(ChunkKind::CameraMapDeflate))?;
        if package.manifest().chunks[ti].frame.is_none() {
            bytes_read += package.manifest().chunks[ti].size;
        }
        let tex = package.read_texture(ti)?;
        if (tex.width, tex.height) != (size, size) {
            return Err(StreamError::Package(format!(
                "layer {l} of frame {frame} is {}x{}, the package's atlas {size}²",
                tex.width, tex.height
            )));
        }
        if tex.level(0).is_none() {
            return Err(missing(ChunkKind::LayerTexture).into());
        }
        let map = package.read_camera_map(mi)?;
        read.push((tex, map.values));
    }
    let decode = |(tex, camera_map): (fvv_package::Texture, Vec<u8>)| {
        let level = tex.level(0).unwrap_or_default();
        let colour = match upload {
            Upload::Native(_) => level.to_vec(),
            Upload::Decoded => {
                decode_rgba8(tex.format, level, size, size).map_err(StreamError::Package)?
            }
        };
        Ok(LoadedLayer { colour, camera_map })
    };
    // Decoding runs a layer per thread: the frame's reads are done, and a
    // layer is what the decoders take.
    let layers: Vec<LoadedLayer> = match upload {
        Upload::Native(_) => read
            .into_iter()
            .map(decode)
            .collect::<Result<_, StreamError>>()?,
        Upload::Decoded => std::thread::scope(|s| {
            let handles: Vec<_> = read
                .into_iter()
                .map(|r| s.spawn(move || decode(r)))
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(StreamError::Package("a decoding thread panicked".into()))
                    })
                })
                .collect::<Result<_, StreamError>>()
        })?,
    };
    Ok(LoadedFrame {
        index: frame,
        positions,
        normals,
        layers,
        relit: None,
        bytes_read,
        load_ms: start.elapsed().as_secs_f64() * 1e3,
    })
}
