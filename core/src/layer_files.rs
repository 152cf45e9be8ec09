//! Layer stacks on disk: `<dir>/layers.json` describes the set, and
//! `<dir>/frame_NNNN/layer_K.png` holds layer K of frame NNNN as an RGBA8
//! PNG (sRGB colour, camera map in alpha: 0 = no data, else the index + 1
//! of the camera in `layers.json`'s `cameras`). PNG keeps the camera map
//! exact, which lossy texture codecs would not.

use std::path::{Path, PathBuf};

use image::RgbaImage;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::layers::LayerStack;

/// The format name in `layers.json`.
pub const FORMAT: &str = "fvv-layers";
/// The newest version this build writes and reads.
pub const VERSION: u32 = 1;

/// Why layer files could not be read or written.
#[derive(Debug, Error)]
pub enum LayerFileError {
    /// File system error.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// `layers.json` is malformed.
    #[error("{path}: {message}")]
    Manifest {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A layer image is unreadable or inconsistent.
    #[error("{path}: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The folder does not hold the frame.
    #[error("{dir}: frame {frame} is not in this layer folder ({why})")]
    Missing {
        /// The layer folder.
        dir: PathBuf,
        /// The frame asked for.
        frame: usize,
        /// Its recorded failure, or that it was not built.
        why: String,
    },
}

/// `layers.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LayersManifest {
    /// Always `"fvv-layers"`.
    pub format: String,
    /// Format version.
    pub version: u32,
    /// The scene the layers were built from, as given on the command line.
    pub scene: String,
    /// λ: layers per frame.
    pub layers: usize,
    /// Texture size (square).
    pub uv_size: u32,
    /// Capture cameras in camera-map order (alpha k names `cameras[k-1]`).
    pub cameras: Vec<String>,
    /// Frames present.
    pub frames: Vec<usize>,
    /// The builder's parameters the layers were made with, when recorded
    /// (a cache is valid only for the same ones).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub build: Option<String>,
    /// Whether every frame of the scene is present. A folder being built,
    /// or one where frames failed, says `false`; a later build into it
    /// builds only the frames it lacks. Older files, written only when
    /// complete, read as `true`.
    #[serde(default = "yes")]
    pub complete: bool,
    /// Frames that could not be built, and why.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub failed: Vec<FailedFrame>,
}

fn yes() -> bool {
    true
}

/// A frame whose layers could not be built.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailedFrame {
    /// The frame.
    pub frame: usize,
    /// Why.
    pub error: String,
}

impl LayersManifest {
    /// Whether layers in a folder with this manifest can stand in for
    /// layers described by `want`: same cameras, size, λ and builder.
    #[must_use]
    pub fn fits(&self, want: &LayersManifest) -> bool {
        self.uv_size == want.uv_size
            && self.layers == want.layers
            && self.cameras == want.cameras
            && self.build == want.build
    }
}

/// A layer folder being filled frame by frame, resumable: frames already
/// in a folder made for the same layers are kept, and after every frame
/// written the manifest lists it (written atomically), so an interrupted
/// build leaves a folder that says what it holds. Safe to share between
/// threads.
#[derive(Debug)]
pub struct LayerFolder {
    dir: PathBuf,
    manifest: std::sync::Mutex<LayersManifest>,
}

impl LayerFolder {
    /// Opens `dir` for the layers `want` describes (its `frames`, `failed`
    /// and `complete` are ignored): the frames of a fitting folder are
    /// kept, anything else starts empty. Nothing is written yet.
    #[must_use]
    pub fn open(dir: &Path, want: LayersManifest) -> Self {
        let kept = read_manifest(dir)
            .ok()
            .filter(|m| m.fits(&want))
            .map(|m| m.frames)
            .unwrap_or_default();
        Self {
            dir: dir.to_path_buf(),
            manifest: std::sync::Mutex::new(LayersManifest {
                frames: kept,
                failed: Vec::new(),
                complete: false,
                ..want
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, LayersManifest> {
        self.manifest
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Whether frame `frame` is in the folder.
    #[must_use]
    pub fn contains(&self, frame: usize) -> bool {
        self.lock().frames.binary_search(&frame).is_ok()
    }

    /// Frame `frame`'s stack, read back.
    pub fn read(&self, frame: usize) -> Result<LayerStack, LayerFileError> {
        let m = self.lock().clone();
        read_stack(&self.dir, frame, &m)
    }

    /// Writes frame `frame`'s stack, then the manifest that lists it.
    pub fn write(&self, frame: usize, stack: &LayerStack) -> Result<(), LayerFileError> {
        write_stack(&self.dir, frame, stack)?;
        let mut m = self.lock();
        if let Err(i) = m.frames.binary_search(&frame) {
            m.frames.insert(i, frame);
        }
        m.failed.retain(|f| f.frame != frame);
        write_manifest(&self.dir, &m)
    }

    /// Records that frame `frame` could not be built.
    pub fn fail(&self, frame: usize, error: String) -> Result<(), LayerFileError> {
        let mut m = self.lock();
        m.failed.retain(|f| f.frame != frame);
        m.failed.push(FailedFrame { frame, error });
        m.failed.sort_by_key(|f| f.frame);
        write_manifest(&self.dir, &m)
    }

    /// Marks the folder complete when it holds every one of `frames`
    /// frames, and writes the manifest; returns it.
    pub fn finish(&self, frames: usize) -> Result<LayersManifest, LayerFileError> {
        let mut m = self.lock();
        m.complete = m.frames.len() == frames && m.frames.iter().copied().eq(0..frames);
        write_manifest(&self.dir, &m)?;
        Ok(m.clone())
    }
}

/// Folder of one frame's layers.
#[must_use]
pub fn frame_dir(dir: &Path, frame: usize) -> PathBuf {
    dir.join(format!("frame_{frame:04}"))
}

/// Path of layer `k` of `frame`.
#[must_use]
pub fn layer_path(dir: &Path, frame: usize, k: usize) -> PathBuf {
    frame_dir(dir, frame).join(format!("layer_{k}.png"))
}

/// Writes `layers.json` atomically (temporary file, then rename).
pub fn write_manifest(dir: &Path, m: &LayersManifest) -> Result<(), LayerFileError> {
    let path = dir.join("layers.json");
    let io = |cause| LayerFileError::Io {
        path: path.clone(),
        cause,
    };
    std::fs::create_dir_all(dir).map_err(io)?;
    let tmp = dir.join("layers.json.tmp");
    let text = serde_json::to_string_pretty(m).map_err(|e| LayerFileError::Manifest {
        path: path.clone(),
        message: e.to_string(),
    })?;
    std::fs::write(&tmp, text).map_err(io)?;
    std::fs::rename(&tmp, &path).map_err(io)
}

/// Reads and checks `layers.json`.
pub fn read_manifest(dir: &Path) -> Result<LayersManifest, LayerFileError> {
    let path = dir.join("layers.json");
    let bytes = std::fs::read(&path).map_err(|cause| LayerFileError::Io {
        path: path.clone(),
        cause,
    })?;
    let bad = |message: String| LayerFileError::Manifest {
        path: path.clone(),
        message,
    };
    let m: LayersManifest = serde_json::from_slice(&bytes).map_err(|e| bad(e.to_string()))?;
    if m.format != FORMAT {
        return Err(bad(format!(
            "`format` is {:?}, expected \"{FORMAT}\"",
            m.format
        )));
    }
    if m.version != VERSION {
        return Err(bad(format!(
            "version {} is not supported (this build reads {VERSION})",
            m.version
        )));
    }
    if m.layers == 0 || m.cameras.is_empty() || m.cameras.len() > 254 {
        return Err(bad(format!(
            "{} layers of {} cameras",
            m.layers,
            m.cameras.len()
        )));
    }
    Ok(m)
}

/// Writes one frame's stack as PNGs.
pub fn write_stack(dir: &Path, frame: usize, stack: &LayerStack) -> Result<(), LayerFileError> {
    let fd = frame_dir(dir, frame);
    std::fs::create_dir_all(&fd).map_err(|cause| LayerFileError::Io {
        path: fd.clone(),
        cause,
    })?;
    // Each layer goes to a file of its own name first and is renamed into
    // place, so a reader (or a second writer of the same frame) never sees
    // half a file.
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    for (k, layer) in stack.layers.iter().enumerate() {
        let path = layer_path(dir, frame, k);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tmp = path.with_extension(format!("{}-{n}.tmp.png", std::process::id()));
        layer
            .save_with_format(&tmp, image::ImageFormat::Png)
            .map_err(|e| LayerFileError::Image {
                path: path.clone(),
                message: e.to_string(),
            })?;
        std::fs::rename(&tmp, &path).map_err(|cause| LayerFileError::Io {
            path: path.clone(),
            cause,
        })?;
    }
    Ok(())
}

/// Reads one frame's stack, checking sizes and camera maps against the manifest.
pub fn read_stack(
    dir: &Path,
    frame: usize,
    m: &LayersManifest,
) -> Result<LayerStack, LayerFileError> {
    if !m.frames.contains(&frame) {
        let why = m.failed.iter().find(|f| f.frame == frame).map_or_else(
            || "not built".to_string(),
            |f| format!("it failed: {}", f.error),
        );
        return Err(LayerFileError::Missing {
            dir: dir.to_path_buf(),
            frame,
            why,
        });
    }
    let mut layers: Vec<RgbaImage> = Vec::with_capacity(m.layers);
    for k in 0..m.layers {
        let path = layer_path(dir, frame, k);
        let bad = |message: String| LayerFileError::Image {
            path: path.clone(),
            message,
        };
        let img = image::open(&path).map_err(|e| bad(e.to_string()))?;
        if img.width() != m.uv_size || img.height() != m.uv_size {
            return Err(bad(format!(
                "{}x{}, expected {}²",
                img.width(),
                img.height(),
                m.uv_size
            )));
        }
        let img = img.to_rgba8();
        if let Some(px) = img.pixels().find(|p| p.0[3] as usize > m.cameras.len()) {
            return Err(bad(format!(
                "camera map value {} but only {} cameras",
                px.0[3],
                m.cameras.len()
            )));
        }
        layers.push(img);
    }
    Ok(LayerStack {
        size: m.uv_size,
        cameras: m.cameras.len(),
        layers,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stack_round_trips() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut a = RgbaImage::new(4, 4);
        a.put_pixel(1, 2, image::Rgba([10, 20, 30, 2]));
        let stack = LayerStack {
            size: 4,
            cameras: 2,
            layers: vec![a.clone(), RgbaImage::new(4, 4)],
        };
        let m = LayersManifest {
            format: FORMAT.into(),
            version: VERSION,
            scene: "s".into(),
            layers: 2,
            uv_size: 4,
            cameras: vec!["a".into(), "b".into()],
            frames: vec![3],
            build: None,
            complete: true,
            failed: Vec::new(),
        };
        write_manifest(dir.path(), &m).expect("manifest");
        write_stack(dir.path(), 3, &stack).expect("stack");
        let back = read_manifest(dir.path()).expect("read");
        assert_eq!(back, m);
        assert_eq!(read_stack(dir.path(), 3, &back).expect("read"), stack);
        // One camera fewer than the maps name: rejected with the file named.
        let short = LayersManifest {
            cameras: vec!["a".into()],
            ..m
        };
        let e = read_stack(dir.path(), 3, &short).expect_err("camera map out of range");
        assert!(e.to_string().contains("layer_0.png"), "{e}");
    }

    #[test]
    fn a_folder_resumes_and_says_what_it_lacks() {
        let dir = tempfile::tempdir().expect("tempdir");
        let want = LayersManifest {
            format: FORMAT.into(),
            version: VERSION,
            scene: "s".into(),
            layers: 1,
            uv_size: 4,
            cameras: vec!["a".into()],
            frames: Vec::new(),
            build: Some("b".into()),
            complete: true,
            failed: Vec::new(),
        };
        let mut img = RgbaImage::new(4, 4);
        img.put_pixel(0, 0, image::Rgba([9, 9, 9, 1]));
        let stack = LayerStack {
            size: 4,
            cameras: 1,
            layers: vec![img],
        };
        let folder = LayerFolder::open(dir.path(), want.clone());
        folder.write(0, &stack).expect("frame 0");
        folder.fail(1, "mesh unreadable".into()).expect("frame 1");
        folder.write(2, &stack).expect("frame 2");
        let m = folder.finish(3).expect("manifest");
        assert!(!m.complete);
        assert_eq!(m.frames, vec![0, 2]);
        assert_eq!(m.failed.len(), 1);
        let e = read_stack(dir.path(), 1, &read_manifest(dir.path()).expect("read"))
            .expect_err("frame 1 is missing");
        assert!(e.to_string().contains("mesh unreadable"), "{e}");

        // Reopened for the same layers: frames 0 and 2 are kept.
        let again = LayerFolder::open(dir.path(), want.clone());
        assert!(again.contains(0) && again.contains(2) && !again.contains(1));
        assert_eq!(again.read(2).expect("kept"), stack);
        again.write(1, &stack).expect("frame 1");
        let m = again.finish(3).expect("manifest");
        assert!(m.complete && m.failed.is_empty());
        assert_eq!(read_manifest(dir.path()).expect("read"), m);

        // For other layers (another λ or builder), nothing is kept.
        let other = LayerFolder::open(
            dir.path(),
            LayersManifest {
                build: Some("c".into()),
                ..want
            },
        );
        assert!(!other.contains(0));
    }

    #[test]
    fn newer_version_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::write(
            dir.path().join("layers.json"),
            r#"{"format":"fvv-layers","version":9,"scene":"","layers":1,"uv_size":4,"cameras":["a"],"frames":[]}"#,
        )
        .expect("write");
        let e = read_manifest(dir.path()).expect_err("newer");
        assert!(e.to_string().contains("version 9"), "{e}");
    }
}
