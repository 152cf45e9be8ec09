//! The capture as the rest of the code uses it: one [`Sequence`] holds the
//! scene, its capture cameras in camera-map order, the UV layout at any
//! size (atlas, charts, seams, one gutter width) and, optionally, a cache
//! folder of built layer stacks. Everything that needs a frame's layers
//! (the command line, the studio, propagation, benchmarks, tests) asks it,
//! so the layer builder's parameters live in one place.
//!
//! Frames are loaded lazily; a layer stack comes from the cache when the
//! cache was built for the same cameras, size, λ and builder parameters,
//! and is built (and written back) otherwise.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

use glam::Vec3;
use image::RgbaImage;
use rayon::prelude::*;
use thiserror::Error;

use crate::camera::Camera;
use crate::detail::SeamFill;
use crate::layer_files::{self, LayerFileError, LayerFolder, LayersManifest};
use crate::layers::{LayerError, LayerParams, LayerStack, UvAtlas, build_layers, seam_pairs};
use crate::raster::{NO_TRI, rasterize_uv};
use crate::scene::{Scene, SceneError};
use crate::texture::LinearImage;

/// Why a frame's data could not be produced.
#[derive(Debug, Error)]
pub enum SequenceError {
    /// The scene or one of its files.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// Building the atlas or the layers.
    #[error(transparent)]
    Layers(#[from] LayerError),
    /// Reading or writing layer files.
    #[error(transparent)]
    Files(#[from] LayerFileError),
    /// Refining a proxy's silhouettes.
    #[error(transparent)]
    Refine(#[from] crate::refine::RefineError),
    /// The scene names no capture camera.
    #[error("the scene has no capture camera")]
    NoCaptureCamera,
    /// A frame index past the end.
    #[error("frame {frame} is past the last frame {last}")]
    FrameOutOfRange {
        /// The frame asked for.
        frame: usize,
        /// The last frame.
        last: usize,
    },
    /// A label grid of zero texels.
    #[error("a label grid of {width}x{height} texels is empty")]
    EmptyGrid {
        /// Width asked for.
        width: u32,
        /// Height asked for.
        height: u32,
    },
}

/// How a [`Sequence`] builds and caches layers.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceParams {
    /// Width in texels of the gutter filled around every UV chart, so
    /// bilinear and mip lookups near a chart edge never read background.
    pub gutter: u32,
    /// The layer builder's parameters; its `layers` (λ) is set per request.
    pub layer: LayerParams,
    /// Folder of cached layer stacks; `None` builds every request afresh.
    pub cache: Option<PathBuf>,
    /// Move each frame's proxy so its outlines follow the capture
    /// photographs' ([`crate::refine`]) before anything uses it; `None`
    /// keeps the positions as captured.
    pub refine: Option<crate::refine::RefineParams>,
}

impl Default for SequenceParams {
    fn default() -> Self {
        Self {
            gutter: 8,
            layer: LayerParams::default(),
            cache: None,
            refine: None,
        }
    }
}

/// A texel grid over the UV square on which labels live: which texels lie
/// in a chart, and which pairs of texels are neighbours across a seam.
#[derive(Debug, Clone, PartialEq)]
pub struct UvGrid {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// Per texel, row-major: its centre lies in a chart.
    pub covered: Vec<bool>,
    /// Texel pairs that are neighbours on the surface across a UV seam.
    pub seams: Vec<(u32, u32)>,
    /// The UV triangles of the charts, when the grid comes from a mesh:
    /// motion in UV space is linear inside each of them.
    pub mesh: Option<crate::meshflow::UvMotionMesh>,
}

impl UvGrid {
    /// Texels in all.
    #[must_use]
    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// No texel at all.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Where a sequence of top layers comes from: a [`Sequence`], or frames
/// held in memory (tests, the studio's own cache).
pub trait TopLayers: Sync {
    /// Frames in the sequence.
    fn frames(&self) -> usize;
    /// Frame `frame`'s top layer on `grid` (RGBA8, sRGB colour, camera map
    /// in alpha, 0 = no data).
    fn top_layer(&self, frame: usize, grid: &UvGrid) -> Result<RgbaImage, SequenceError>;
}

/// In-memory frames: already the grid's size, as tests build them.
impl TopLayers for Vec<RgbaImage> {
    fn frames(&self) -> usize {
        self.len()
    }

    fn top_layer(&self, frame: usize, grid: &UvGrid) -> Result<RgbaImage, SequenceError> {
        let img = self.get(frame).ok_or(SequenceError::FrameOutOfRange {
            frame,
            last: self.len().saturating_sub(1),
        })?;
        Ok(fit_to(img.clone(), grid))
    }
}

/// A capture scene with its UV layout, layer builder and layer cache.
#[derive(Debug)]
pub struct Sequence {
    scene: Scene,
    cameras: Vec<Camera>,
    params: SequenceParams,
    atlases: Mutex<HashMap<u32, Arc<UvAtlas>>>,
    seam_fills: Mutex<HashMap<u32, Arc<SeamFill>>>,
    /// Cache folders opened so far, by (size, λ).
    folders: Mutex<HashMap<(u32, usize), Arc<LayerFolder>>>,
    /// Refined positions computed so far, by frame.
    refined: Mutex<HashMap<usize, Arc<Vec<Vec3>>>>,
}

impl Sequence {
    /// Opens the scene at `path` (its folder or its `scene.json`).
    pub fn open(path: &Path, params: SequenceParams) -> Result<Self, SequenceError> {
        Self::new(Scene::open(path)?, params)
    }

    /// Wraps an opened scene.
    pub fn new(scene: Scene, params: SequenceParams) -> Result<Self, SequenceError> {
        if scene.capture.is_empty() {
            return Err(SequenceError::NoCaptureCamera);
        }
        let cameras = scene
            .capture
            .iter()
            .map(|&i| scene.cameras[i].clone())
            .collect();
        Ok(Self {
            scene,
            cameras,
            params,
            atlases: Mutex::new(HashMap::new()),
            seam_fills: Mutex::new(HashMap::new()),
            folders: Mutex::new(HashMap::new()),
            refined: Mutex::new(HashMap::new()),
        })
    }

    /// The scene.
    #[must_use]
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// How layers are built and cached.
    #[must_use]
    pub fn params(&self) -> &SequenceParams {
        &self.params
    }

    /// Frames in the sequence.
    #[must_use]
    pub fn frames(&self) -> usize {
        self.scene.frames()
    }

    /// The capture cameras in camera-map order (index + 1 in a layer's alpha).
    #[must_use]
    pub fn cameras(&self) -> &[Camera] {
        &self.cameras
    }

    /// Names of the capture cameras, in camera-map order.
    #[must_use]
    pub fn camera_names(&self) -> Vec<String> {
        self.cameras.iter().map(|c| c.name.clone()).collect()
    }

    fn check_frame(&self, frame: usize) -> Result<(), SequenceError> {
        let n = self.frames();
        if frame >= n {
            return Err(SequenceError::FrameOutOfRange {
                frame,
                last: n.saturating_sub(1),
            });
        }
        Ok(())
    }

    /// The atlas at `size`², built once per size.
    pub fn atlas(&self, size: u32) -> Result<Arc<UvAtlas>, SequenceError> {
        let mut map = self.atlases.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(a) = map.get(&size) {
            return Ok(a.clone());
        }
        let a = Arc::new(UvAtlas::new(
            &self.scene.topology,
            size,
            self.params.gutter,
        )?);
        map.insert(size, a.clone());
        Ok(a)
    }

    /// The seam-aware gutter fill of the `size`² atlas
    /// ([`crate::detail::SeamFill`], default width), built once per size.
    pub fn seam_fill(&self, size: u32) -> Result<Arc<SeamFill>, SequenceError> {
        if size == 0 {
            return Err(SequenceError::EmptyGrid {
                width: size,
                height: size,
            });
        }
        let mut map = self
            .seam_fills
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        if let Some(s) = map.get(&size) {
            return Ok(s.clone());
        }
        let s = Arc::new(SeamFill::new(&self.scene.topology, size, size));
        map.insert(size, s.clone());
        Ok(s)
    }

    /// The label grid of `width` × `height` texels over the UV square.
    pub fn grid(&self, width: u32, height: u32) -> Result<UvGrid, SequenceError> {
        if width == 0 || height == 0 {
            return Err(SequenceError::EmptyGrid { width, height });
        }
        let topo = &self.scene.topology;
        let covered = if width == height {
            let atlas = self.atlas(width)?;
            atlas.texels.tri.iter().map(|&t| t != NO_TRI).collect()
        } else {
            rasterize_uv(&topo.uvs, &topo.tri_uvs, width, height)
                .tri
                .iter()
                .map(|&t| t != NO_TRI)
                .collect()
        };
        Ok(UvGrid {
            width,
            height,
            covered,
            seams: seam_pairs(topo, width, height),
            mesh: Some(crate::meshflow::UvMotionMesh {
                uvs: topo.uvs.clone(),
                tris: topo.tri_uvs.clone(),
            }),
        })
    }

    /// Frame `frame`'s vertex positions.
    pub fn positions(&self, frame: usize) -> Result<Vec<Vec3>, SequenceError> {
        self.check_frame(frame)?;
        let Some(rp) = &self.params.refine else {
            return Ok(self.scene.load_positions(frame)?);
        };
        let cached = self
            .refined
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&frame)
            .cloned();
        if let Some(p) = cached {
            return Ok(p.as_ref().clone());
        }
        let captured = self.scene.load_positions(frame)?;
        let photos = self.capture_images(frame)?;
        let (p, _) = crate::refine::refine_silhouettes(
            &self.scene.topology,
            &captured,
            &self.cameras,
            &photos,
            rp,
        )?;
        self.refined
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(frame, Arc::new(p.clone()));
        Ok(p)
    }

    /// Frame `frame`'s capture images, in camera-map order (decoded in parallel).
    pub fn capture_images(&self, frame: usize) -> Result<Vec<LinearImage>, SequenceError> {
        self.check_frame(frame)?;
        Ok(self
            .scene
            .capture
            .par_iter()
            .map(|&c| self.scene.load_image(c, frame))
            .collect::<Result<Vec<_>, _>>()?)
    }

    /// Builds frame `frame`'s λ = `layers` stack at `size`² from `positions`
    /// and `images` already loaded (no cache): the one place layers are built.
    pub fn build_stack_from(
        &self,
        size: u32,
        layers: usize,
        positions: &[Vec3],
        images: &[LinearImage],
    ) -> Result<LayerStack, SequenceError> {
        let atlas = self.atlas(size)?;
        let params = LayerParams {
            layers: layers.min(self.cameras.len()),
            ..self.params.layer.clone()
        };
        Ok(build_layers(
            &atlas,
            &self.scene.topology,
            positions,
            &self.cameras,
            images,
            &params,
        )?)
    }

    /// Builds frame `frame`'s stack of `layers` layers at `size`², ignoring the cache.
    pub fn build_stack(
        &self,
        frame: usize,
        size: u32,
        layers: usize,
    ) -> Result<LayerStack, SequenceError> {
        let positions = self.positions(frame)?;
        let images = self.capture_images(frame)?;
        self.build_stack_from(size, layers, &positions, &images)
    }

    /// Frame `frame`'s stack of `layers` layers at `size`²: from the cache
    /// when it holds it, else built (and cached when there is a cache).
    pub fn layer_stack(
        &self,
        frame: usize,
        size: u32,
        layers: usize,
    ) -> Result<LayerStack, SequenceError> {
        self.check_frame(frame)?;
        let layers = layers.clamp(1, self.cameras.len());
        let Some(folder) = self.cache(size, layers) else {
            return self.build_stack(frame, size, layers);
        };
        if folder.contains(frame)
            && let Ok(stack) = folder.read(frame)
        {
            return Ok(stack);
        }
        let stack = self.build_stack(frame, size, layers)?;
        // The cache is a convenience: failing to write it is not an error.
        let _ = folder.write(frame, &stack);
        Ok(stack)
    }

    /// Frame `frame`'s top layer at `size`², cached like [`Self::layer_stack`].
    pub fn top_layer_at(&self, frame: usize, size: u32) -> Result<RgbaImage, SequenceError> {
        let stack = self.layer_stack(frame, size, 1)?;
        Ok(stack
            .layers
            .into_iter()
            .next()
            .unwrap_or_else(|| RgbaImage::new(size, size)))
    }

    /// Whether the cache already holds frame `frame`'s stack of `layers` at `size`².
    #[must_use]
    pub fn is_cached(&self, frame: usize, size: u32, layers: usize) -> bool {
        self.cache(size, layers.clamp(1, self.cameras.len()))
            .is_some_and(|f| f.contains(frame))
    }

    /// The manifest of layers of `layers` layers at `size`² built by this
    /// sequence (no frames yet): what a folder of them must fit.
    #[must_use]
    pub fn manifest(&self, size: u32, layers: usize) -> LayersManifest {
        LayersManifest {
            format: layer_files::FORMAT.into(),
            version: layer_files::VERSION,
            scene: self.scene.root.display().to_string(),
            layers,
            uv_size: size,
            cameras: self.camera_names(),
            frames: Vec::new(),
            build: Some(format!(
                "gutter {} {:?}",
                self.params.gutter, self.params.layer
            )),
            complete: false,
            failed: Vec::new(),
        }
    }

    /// Deletes the cache folder and forgets what it held; layers are built
    /// again as they are asked for. Nothing to do without a cache.
    pub fn clear_cache(&self) -> std::io::Result<()> {
        let Some(root) = &self.params.cache else {
            return Ok(());
        };
        let mut map = self.folders.lock().unwrap_or_else(PoisonError::into_inner);
        map.clear();
        match std::fs::remove_dir_all(root) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }

    /// The cache folder of stacks of `layers` layers at `size`², opened once.
    fn cache(&self, size: u32, layers: usize) -> Option<Arc<LayerFolder>> {
        let root = self.params.cache.as_ref()?;
        let mut map = self.folders.lock().unwrap_or_else(PoisonError::into_inner);
        let folder = map.entry((size, layers)).or_insert_with(|| {
            let dir = root.join(format!("uv{size}-l{layers}"));
            Arc::new(LayerFolder::open(&dir, self.manifest(size, layers)))
        });
        Some(folder.clone())
    }
}

impl TopLayers for Sequence {
    fn frames(&self) -> usize {
        Sequence::frames(self)
    }

    /// Built on the square atlas of the grid's larger side, then resampled
    /// to the grid when it is not square.
    fn top_layer(&self, frame: usize, grid: &UvGrid) -> Result<RgbaImage, SequenceError> {
        let top = self.top_layer_at(frame, grid.width.max(grid.height))?;
        Ok(fit_to(top, grid))
    }
}

/// `img` at the grid's size: as it is when it fits, else resampled.
fn fit_to(img: RgbaImage, grid: &UvGrid) -> RgbaImage {
    if img.dimensions() == (grid.width, grid.height) {
        img
    } else {
        resample_layer(&img, grid.width, grid.height)
    }
}

/// A top layer resampled to `width` × `height` over the same UV square:
/// colour bilinear over the taps with data, alpha (the camera map) from
/// the tap with data nearest the sample; alpha 0 where no tap has data.
fn resample_layer(src: &RgbaImage, width: u32, height: u32) -> RgbaImage {
    if src.width() == 0 || src.height() == 0 {
        return RgbaImage::new(width, height);
    }
    let (sw, sh) = (src.width() as f32, src.height() as f32);
    let (mx, my) = (src.width() - 1, src.height() - 1);
    RgbaImage::from_fn(width, height, |x, y| {
        let fx = ((x as f32 + 0.5) * sw / width as f32 - 0.5).clamp(0.0, mx as f32);
        let fy = ((y as f32 + 0.5) * sh / height as f32 - 0.5).clamp(0.0, my as f32);
        let (x0, y0) = (fx.floor() as u32, fy.floor() as u32);
        let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
        let mut rgb = [0.0f32; 3];
        let (mut wsum, mut best, mut alpha) = (0.0f32, 0.0f32, 0u8);
        for (dx, dy, wt) in [
            (0, 0, (1.0 - tx) * (1.0 - ty)),
            (1, 0, tx * (1.0 - ty)),
            (0, 1, (1.0 - tx) * ty),
            (1, 1, tx * ty),
        ] {
            let p = src.get_pixel((x0 + dx).min(mx), (y0 + dy).min(my)).0;
            if p[3] == 0 {
                continue;
            }
            for (c, v) in rgb.iter_mut().zip(p) {
                *c += wt * f32::from(v);
            }
            wsum += wt;
            if wt >= best {
                (best, alpha) = (wt, p[3]);
            }
        }
        if wsum <= 0.0 {
            return image::Rgba([0, 0, 0, 0]);
        }
        let c = rgb.map(|v| (v / wsum).round().clamp(0.0, 255.0) as u8);
        image::Rgba([c[0], c[1], c[2], alpha])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_keeps_colours_and_camera_ids_and_skips_empty_texels() {
        // Left half camera 3 in red, right half camera 5 in blue, one empty column.
        let src = RgbaImage::from_fn(8, 8, |x, _| match x {
            0..=3 => image::Rgba([200, 0, 0, 3]),
            4 => image::Rgba([0, 0, 0, 0]),
            _ => image::Rgba([0, 0, 200, 5]),
        });
        let out = resample_layer(&src, 4, 3);
        assert_eq!(out.dimensions(), (4, 3));
        for y in 0..3 {
            assert_eq!(out.get_pixel(0, y).0, [200, 0, 0, 3]);
            assert_eq!(out.get_pixel(3, y).0, [0, 0, 200, 5]);
            // Straddles the empty column: only texels with data blend.
            let p = out.get_pixel(2, y).0;
            assert!(p[3] == 3 || p[3] == 5, "{p:?}");
            assert_eq!(p[1], 0);
        }
        let empty = resample_layer(&RgbaImage::new(8, 8), 3, 5);
        assert!(empty.pixels().all(|p| p.0 == [0, 0, 0, 0]));
    }

    #[test]
    fn in_memory_frames_are_fitted_to_the_grid_and_bounded() {
        let frames = vec![RgbaImage::from_pixel(4, 4, image::Rgba([9, 9, 9, 1]))];
        let grid = UvGrid {
            width: 2,
            height: 2,
            covered: vec![true; 4],
            seams: Vec::new(),
            mesh: None,
        };
        let top = frames.top_layer(0, &grid).expect("frame 0");
        assert_eq!(top.dimensions(), (2, 2));
        assert_eq!(top.get_pixel(1, 1).0, [9, 9, 9, 1]);
        let e = frames.top_layer(1, &grid).expect_err("past the end");
        assert!(matches!(
            e,
            SequenceError::FrameOutOfRange { frame: 1, last: 0 }
        ));
    }
}
