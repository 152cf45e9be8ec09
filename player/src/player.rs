//! Playing a layered package: a [`FrameStream`] loading ahead, a
//! [`LayeredPass`] in the colour format the device samples, and the
//! capture cameras of the manifest, so an app renders any frame for any
//! camera pose into its own texture view.

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use glam::{Mat4, Vec2};
use thiserror::Error;

use fvv_core::blend::BlendRule;
use fvv_core::camera::Camera;
use fvv_core::render::RenderParams;
use fvv_package::manifest::RuntimeCamera;

use crate::formats::{Upload, decodable, upload_format};
use crate::layered::{IndexedMesh, LayerData, LayeredPass, LayeredPassError};
use crate::stream::{FrameStream, LoadedFrame, PackageInfo, StreamError, StreamParams};

/// Why a package cannot be played.
#[derive(Debug, Error)]
pub enum PlayerError {
    /// Opening or streaming the package.
    #[error(transparent)]
    Stream(#[from] StreamError),
    /// The GPU pass refused something.
    #[error(transparent)]
    Pass(#[from] LayeredPassError),
    /// The relighting pass refused something.
    #[error(transparent)]
    Relight(#[from] crate::relight::RelightPassError),
    /// The layers' format can neither be sampled nor decoded here.
    #[error("{0:?} layers can be neither sampled by this device nor decoded by the player")]
    Format(fvv_package::TextureFormat),
    /// A camera of the manifest is not a valid camera.
    #[error("camera {name}: {reason}")]
    Camera {
        /// The camera's name.
        name: String,
        /// Why.
        reason: String,
    },
    /// Nothing was shown yet.
    #[error("no frame shown yet: call show first")]
    NoFrame,
}

/// The capture camera a manifest entry describes.
pub fn runtime_camera(c: &RuntimeCamera) -> Result<Camera, PlayerError> {
    let right = c.forward.cross(c.up);
    let pose = Mat4::from_cols(
        right.extend(0.0),
        c.up.extend(0.0),
        (-c.forward).extend(0.0),
        c.position.extend(1.0),
    );
    Camera::new(&c.name, c.width, c.height, c.fx, c.fy, c.cx, c.cy, pose).map_err(|e| {
        PlayerError::Camera {
            name: c.name.clone(),
            reason: e.to_string(),
        }
    })
}

/// The renderer's blend rule for a manifest's `blend.rule`.
#[must_use]
pub fn blend_rule(rule: fvv_package::manifest::BlendRule) -> BlendRule {
    use fvv_package::manifest::BlendRule as Stored;
    match rule {
        Stored::Paper => BlendRule::Paper,
        Stored::Ulr => BlendRule::Ulr,
        Stored::Natural => BlendRule::Natural,
    }
}

/// What showing a frame cost.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ShowStats {
    /// Milliseconds the loading thread spent reading and decoding it.
    pub load_ms: f64,
    /// Milliseconds this thread waited for it.
    pub wait_ms: f64,
    /// Milliseconds spent handing it to the GPU (queue writes).
    pub upload_ms: f64,
    /// Bytes read from the file.
    pub bytes_read: u64,
}

impl ShowStats {
    /// What showing `f` cost: its load, the wait for it, and the upload
    /// begun at `upload_start`.
    pub(crate) fn new(f: &LoadedFrame, wait_ms: f64, upload_start: Instant) -> Self {
        Self {
            load_ms: f.load_ms,
            wait_ms,
            upload_ms: upload_start.elapsed().as_secs_f64() * 1e3,
            bytes_read: f.bytes_read,
        }
    }
}

/// Frame `frame` from `stream`, waiting at most `wait`, with the
/// milliseconds waited; None when it is not loaded in time.
pub(crate) fn fetch(
    stream: &FrameStream,
    frame: u32,
    wait: Duration,
) -> Result<Option<(Arc<LoadedFrame>, f64)>, StreamError> {
    let t = Instant::now();
    Ok(stream
        .get(frame, wait)?
        .map(|f| (f, t.elapsed().as_secs_f64() * 1e3)))
}

/// A layered package playing on a device.
#[derive(Debug)]
pub struct Player {
    stream: FrameStream,
    info: PackageInfo,
    pass: LayeredPass,
    cameras: Vec<Camera>,
    uvs: Vec<Vec2>,
    upload: Upload,
    shown: Option<Arc<LoadedFrame>>,
    /// k, γ, the blend rule and λ of the manifest.
    pub params: RenderParams,
}

impl Player {
    /// Opens `path` for `device`: picks the upload path from the device's
    /// features ([`upload_format`]: the package's format where the device
    /// samples it, else decoded) and starts loading a ring of `ring` frames.
    pub fn open(device: &wgpu::Device, path: &Path, ring: usize) -> Result<Self, PlayerError> {
        Self::open_with(device, path, ring, None)
    }

    /// [`Player::open`] with the upload path forced (`None`: chosen), e.g.
    /// decoded RGBA8 on a software rasteriser, which decodes a compressed
    /// texture again at every fetch; a native path is refused where the
    /// device cannot take it.
    pub fn open_with(
        device: &wgpu::Device,
        path: &Path,
        ring: usize,
        upload: Option<Upload>,
    ) -> Result<Self, PlayerError> {
        // The format is known only from the manifest: open once to read it.
        let probe = fvv_package::Package::open(path).map_err(StreamError::from)?;
        let m = probe.manifest();
        let format = m
            .chunks
            .iter()
            .filter(|c| c.kind == fvv_package::ChunkKind::LayerTexture)
            .find_map(|c| c.texture.map(|t| t.format))
            .ok_or_else(|| StreamError::Unsupported("no layer textures".into()))?;
        let upload = match upload {
            None => upload_format(format, m.texture_size, device.features()),
            Some(Upload::Native(_)) => upload_format(format, m.texture_size, device.features())
                .filter(|u| matches!(u, Upload::Native(_))),
            Some(Upload::Decoded) => decodable(format).then_some(Upload::Decoded),
        }
        .ok_or(PlayerError::Format(format))?;
        drop(probe);
        let (info, stream) = FrameStream::open(
            path,
            &StreamParams {
                ring,
                upload,
                relit: false,
            },
        )?;
        let cameras = info
            .manifest
            .cameras
            .iter()
            .map(runtime_camera)
            .collect::<Result<Vec<_>, _>>()?;
        let pass =
            LayeredPass::with_format(device, info.manifest.texture_size, upload.colour_format())?;
        let params = RenderParams {
            k: info.manifest.blend.k as usize,
            gamma: info.manifest.blend.gamma,
            layers: info.manifest.layers as usize,
            blend: blend_rule(info.manifest.blend.rule),
            ..RenderParams::default()
        };
        Ok(Self {
            stream,
            uvs: info.mesh.uvs.clone(),
            info,
            pass,
            cameras,
            upload,
            shown: None,
            params,
        })
    }

    /// What the package holds.
    #[must_use]
    pub fn info(&self) -> &PackageInfo {
        &self.info
    }

    /// The capture cameras, in camera-map order.
    #[must_use]
    pub fn cameras(&self) -> &[Camera] {
        &self.cameras
    }

    /// How the layers reach the GPU on this device.
    #[must_use]
    pub fn upload(&self) -> Upload {
        self.upload
    }

    /// The stream (ring occupancy, frame count).
    #[must_use]
    pub fn stream(&self) -> &FrameStream {
        &self.stream
    }

    /// The frame on the GPU now.
    #[must_use]
    pub fn shown(&self) -> Option<u32> {
        self.shown.as_ref().map(|f| f.index)
    }

    /// Makes `frame` the one drawn, waiting at most `wait` for the loader.
    /// Returns None (the previous frame stays) when it is not loaded in
    /// time, else what it cost.
    pub fn show(
        &mut self,
        queue: &wgpu::Queue,
        frame: u32,
        wait: Duration,
    ) -> Result<Option<ShowStats>, PlayerError> {
        if self.shown() == Some(frame) {
            return Ok(Some(ShowStats::default()));
        }
        let Some((f, wait_ms)) = fetch(&self.stream, frame, wait)? else {
            return Ok(None);
        };
        let t = Instant::now();
        self.pass.set_indexed_mesh(
            queue,
            &IndexedMesh {
                positions: &f.positions,
                normals: &f.normals,
                uvs: &self.uvs,
                indices: &self.info.mesh.indices,
            },
        )?;
        let layers: Vec<LayerData<'_>> = f
            .layers
            .iter()
            .map(|l| LayerData {
                colour: &l.colour,
                camera_map: &l.camera_map,
            })
            .collect();
        self.pass
            .set_layer_data(queue, &layers, self.cameras.len())?;
        let stats = ShowStats::new(&f, wait_ms, t);
        self.shown = Some(f);
        Ok(Some(stats))
    }

    /// Draws the view at `samples` per pixel: 1, or
    /// [`crate::layered::MSAA_SAMPLES`] multisampled and resolved (see
    /// [`LayeredPass::set_samples`]; [`crate::layered::msaa_supported`]
    /// says whether an adapter can).
    pub fn set_samples(&mut self, samples: u32) -> Result<(), PlayerError> {
        self.pass.set_samples(samples)?;
        Ok(())
    }

    /// Samples per pixel the view is drawn at (see [`Player::set_samples`]).
    #[must_use]
    pub fn samples(&self) -> u32 {
        self.pass.samples()
    }

    /// Records the shown frame seen from `viewer` into `target` (a
    /// [`crate::LAYERED_TARGET_FORMAT`] view), with [`Player::params`].
    pub fn encode(
        &mut self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        viewer: &Camera,
        target: &wgpu::TextureView,
    ) -> Result<(), PlayerError> {
        if self.shown.is_none() {
            return Err(PlayerError::NoFrame);
        }
        self.pass
            .encode(queue, encoder, viewer, &self.cameras, &self.params, target)?;
        Ok(())
    }
}
