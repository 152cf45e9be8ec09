//! A layered package read back onto its capture: each frame's dequantised
//! positions on the capture's topology and its λ layers decoded from their
//! block-compressed colour and lossless camera maps, as a
//! [`LayerStack`] the CPU reference renderer takes. What `fvv eval
//! --package` renders, so the loss a package costs is measured with the
//! same renderer and mask as the uncompressed layers.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use glam::Vec3;
use image::RgbaImage;

use fvv_core::layers::LayerStack;
use fvv_core::sequence::Sequence;
use fvv_package::{ChunkKind, Manifest, Package};

use crate::layered::split_at_seams;
use crate::{ExportError, decode_level};

/// A layered package opened against the sequence it was exported from.
pub struct LayeredReadback {
    package: Package<BufReader<File>>,
    /// Capture vertex of each package vertex.
    source: Vec<u32>,
    cameras: usize,
}

impl std::fmt::Debug for LayeredReadback {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LayeredReadback")
            .field("frames", &self.manifest().frame_count)
            .field("layers", &self.manifest().layers)
            .finish_non_exhaustive()
    }
}

impl LayeredReadback {
    /// Opens `path` and checks that it is a layered package of `seq`: the
    /// same cameras and the same mesh once split at UV seams.
    pub fn open(path: &Path, seq: &Sequence) -> Result<Self, ExportError> {
        let package = Package::open(path)?;
        let m = package.manifest();
        if !m.modes.layered {
            return Err(ExportError::Input(format!(
                "{} holds no layered mode",
                path.display()
            )));
        }
        let cameras = seq.cameras().len();
        if m.cameras.len() != cameras {
            return Err(ExportError::Input(format!(
                "{} names {} cameras, the scene has {cameras}",
                path.display(),
                m.cameras.len()
            )));
        }
        let split = split_at_seams(seq);
        if split.source.len() != m.geometry.vertex_count as usize
            || split.indices.len() / 3 != m.geometry.triangle_count as usize
        {
            return Err(ExportError::Input(format!(
                "{}: {} vertices and {} triangles, the scene's mesh split at its seams has {} and {}",
                path.display(),
                m.geometry.vertex_count,
                m.geometry.triangle_count,
                split.source.len(),
                split.indices.len() / 3
            )));
        }
        Ok(Self {
            package,
            source: split.source,
            cameras,
        })
    }

    /// The package's manifest.
    #[must_use]
    pub fn manifest(&self) -> &Manifest {
        self.package.manifest()
    }

    /// Package frame `frame`: `base` (the capture's positions, which keep
    /// any vertex no triangle uses) with every used vertex replaced by its
    /// dequantised position, and the decoded λ layers (sRGB colour, camera
    /// map in alpha).
    pub fn frame(
        &mut self,
        frame: u32,
        mut base: Vec<Vec3>,
    ) -> Result<(Vec<Vec3>, LayerStack), ExportError> {
        let positions = self.package.read_positions(frame)?;
        let n = base.len();
        for (&v, p) in self.source.iter().zip(positions) {
            let slot = base.get_mut(v as usize).ok_or_else(|| {
                ExportError::Input(format!(
                    "package vertex names capture vertex {v}, the frame has {n}"
                ))
            })?;
            *slot = p;
        }
        let size = self.manifest().texture_size;
        let mut layers = Vec::with_capacity(self.manifest().layers as usize);
        for l in 0..self.manifest().layers {
            let missing = |kind| {
                ExportError::Package(fvv_package::PackageError::MissingChunk {
                    kind,
                    frame: Some(frame),
                    layer: Some(l),
                })
            };
            let ti = self
                .package
                .lookup(ChunkKind::LayerTexture, frame, Some(l))
                .ok_or_else(|| missing(ChunkKind::LayerTexture))?;
            let tex = self.package.read_texture(ti)?;
            let level = tex
                .level(0)
                .ok_or_else(|| missing(ChunkKind::LayerTexture))?;
            let mut rgba = decode_level(tex.format, level, tex.width, tex.height)?;
            let mi = self
                .package
                .lookup(ChunkKind::CameraMapDeflate, frame, Some(l))
                .ok_or_else(|| missing(ChunkKind::CameraMapDeflate))?;
            let map = self.package.read_camera_map(mi)?;
            for (p, &c) in rgba.chunks_exact_mut(4).zip(&map.values) {
                p[3] = c;
            }
            let img = RgbaImage::from_raw(size, size, rgba).ok_or_else(|| {
                ExportError::Input(format!("layer {l} of frame {frame} is not {size}²"))
            })?;
            layers.push(img);
        }
        Ok((
            base,
            LayerStack {
                size,
                cameras: self.cameras,
                layers,
            },
        ))
    }
}
