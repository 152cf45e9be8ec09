//! Deterministic synthetic multi-view captures with exact ground truth: the
//! built-in sample.
//!
//! [`write_sample`] renders an animated mannequin ([`Figure`]) from a ring of
//! capture cameras and held-out cameras between them, and writes it in the
//! `fvv-scene` format: per-frame OBJs, images, ground-truth material label
//! maps in UV space, and held-out images relit by a second light. Because the
//! figure and its [`materials`](material_at) are analytic in surface
//! parameters, every label is exact, and the `proxy` variant can simulate
//! tracking drift whose truth is known.
//!
//! This crate depends on `fvv-core` only (cameras, rasteriser, shading, label
//! maps, scene types); it knows nothing of the app, the player or any UI.

mod figure;
mod materials;
mod render;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use glam::Vec3;
use rayon::prelude::*;
use thiserror::Error;

use fvv_core::camera::Camera;
use fvv_core::labels::{LabelError, write_label_png};
use fvv_core::mesh::{vertex_normals, write_obj};
use fvv_core::scene::{
    CameraDesc, FORMAT, LightDesc, Lights, MaterialDesc, SceneFile, VERSION, expand_template,
};
use fvv_core::shading::{PhongParams, ShadowMap, ShadowParams};

pub use figure::Figure;
pub use materials::{MATERIALS, material_at};

use render::{Light, encode_png, label_map, material_maps, render_view};

/// Path template of the per-frame meshes, relative to `scene.json`.
pub const MESH_TEMPLATE: &str = "meshes/frame_{frame:04}.obj";
/// Path template of the camera images.
pub const IMAGE_TEMPLATE: &str = "images/{camera}/frame_{frame:04}.png";
/// Path template of the ground-truth label maps.
pub const LABELS_TEMPLATE: &str = "labels_uv/frame_{frame:04}.png";
/// Path template of the relit held-out images (the folder the format's
/// layout names, `images_relit/`).
pub const RELIT_TEMPLATE: &str = "images_relit/{camera}/frame_{frame:04}.png";

/// Number of capture cameras, and of held-out cameras between them.
pub const RING_CAMERAS: usize = 8;
/// Distance of the cameras from the vertical axis, metres.
pub const RING_RADIUS: f32 = 3.2;
/// Height of the cameras, metres.
pub const RING_HEIGHT: f32 = 1.3;
/// The point every camera looks at (the figure's middle).
pub const LOOK_AT: Vec3 = Vec3::new(0.0, 0.95, 0.0);
/// Vertical field of view of every camera, degrees.
pub const FOV_Y_DEGREES: f32 = 40.0;

/// What to generate.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleParams {
    /// Number of frames; the motion loops once over the whole sequence.
    pub frames: usize,
    /// Width and height of every camera image, pixels.
    pub image_size: u32,
    /// Width and height of the `labels_uv` maps, texels.
    pub uv_size: u32,
    /// Write an imperfectly tracked proxy mesh instead of the exact one: it
    /// keeps frame 0's topology and UVs but slides over the true surface,
    /// so the true labels drift across the UV map over time.
    pub proxy: bool,
    /// Scale of the proxy's drift field: 1 is the sample's own (a slow
    /// slide, about 3 % of a chart after 60 frames), 2 slides twice as far
    /// at every frame. Positive, and at most [`max_drift_scale`] for the
    /// number of frames, where the slide could start to fold the proxy.
    /// Only the proxy (`proxy: true`) slides.
    pub drift: f32,
    /// The whole figure yaws about the vertical axis through its root by
    /// this many degrees over the sequence (linearly, frame 0 unturned),
    /// under the fixed cameras and light, so the shading baked into every
    /// surface point changes; 0 turns nothing. Labels and albedo live on
    /// the surface and do not change.
    pub turn_degrees: f32,
    /// Frames per second written to `scene.json`.
    pub fps: f64,
}

impl Default for SampleParams {
    fn default() -> Self {
        Self {
            frames: 60,
            image_size: 512,
            uv_size: 1024,
            proxy: false,
            drift: 1.0,
            turn_degrees: 0.0,
            fps: 30.0,
        }
    }
}

/// Why a sample could not be written.
#[derive(Debug, Error)]
pub enum SampleError {
    /// A file or folder could not be written.
    #[error("{path}: {cause}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// A label map could not be written.
    #[error(transparent)]
    Labels(#[from] LabelError),
    /// The parameters are unusable.
    #[error("invalid sample parameters: {0}")]
    Invalid(String),
    /// The drift scale is not positive, or large enough to fold the proxy.
    #[error(
        "drift scale {scale} is not usable for {frames} frames: it must be positive and at most {max:.3}, beyond which the proxy's slide could fold"
    )]
    Drift {
        /// The scale asked for.
        scale: f32,
        /// The sample's number of frames.
        frames: usize,
        /// The largest scale that keeps the warp fold-free over them.
        max: f32,
    },
    /// A path template of the scene format cannot be expanded.
    #[error(transparent)]
    Template(#[from] fvv_core::scene::TemplateError),
    /// The caller asked to stop.
    #[error("cancelled")]
    Cancelled,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SampleError + '_ {
    move |cause| SampleError::Io {
        path: path.to_path_buf(),
        cause,
    }
}

/// The sample's exact surface in UV space (the exact mesh, not the proxy),
/// for scoring what is estimated from its images.
#[derive(Debug, Clone)]
pub struct SurfaceTruth {
    /// Material label per texel (0 = no surface).
    pub labels: fvv_core::labels::LabelMap,
    /// Linear albedo per texel, row-major.
    pub albedo: Vec<Vec3>,
    /// Specular strength `i_s` per texel (constant per material).
    pub specular: Vec<f32>,
}

/// The exact labels, albedo and specular strength on a `size`² texel grid
/// of the figure's UV atlas.
#[must_use]
pub fn surface_truth(size: u32) -> SurfaceTruth {
    let (labels, albedo, specular) = material_maps(&Figure::new(), size);
    SurfaceTruth {
        labels,
        albedo,
        specular,
    }
}

/// Unit direction towards the light the capture images are lit by.
#[must_use]
pub fn capture_light() -> Vec3 {
    Vec3::new(-0.45, 0.75, 0.5).normalize_or_zero()
}

/// Unit direction towards the light of the relit held-out images.
#[must_use]
pub fn novel_light() -> Vec3 {
    Vec3::new(0.7, 0.45, -0.55).normalize_or_zero()
}

/// The capture cameras `cap_00..` (a ring at 45° steps, `cap_00` on +Z in
/// front of the figure) and the held-out cameras `nov_00..` halfway between
/// them, all `image_size`² pixels.
pub fn cameras(image_size: u32) -> Result<(Vec<Camera>, Vec<Camera>), SampleError> {
    let ring = |prefix: &str, offset: f32| {
        (0..RING_CAMERAS)
            .map(|k| {
                let a = (k as f32 + offset) * std::f32::consts::TAU / RING_CAMERAS as f32;
                let eye = Vec3::new(RING_RADIUS * a.sin(), RING_HEIGHT, RING_RADIUS * a.cos());
                Camera::look_at(
                    format!("{prefix}_{k:02}"),
                    image_size,
                    image_size,
                    FOV_Y_DEGREES.to_radians(),
                    eye,
                    LOOK_AT,
                )
                .map_err(|e| SampleError::Invalid(format!("camera {prefix}_{k:02}: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()
    };
    Ok((ring("cap", 0.0)?, ring("nov", 0.5)?))
}

fn light_desc(d: Vec3) -> Option<LightDesc> {
    let p = PhongParams::default();
    Some(LightDesc {
        direction_to_light: d.to_array().map(f64::from),
        strength: Some(f64::from(p.diffuse)),
        ambient: Some(f64::from(p.ambient)),
    })
}

/// The `scene.json` of a sample with these parameters.
pub fn scene_file(params: &SampleParams) -> Result<SceneFile, SampleError> {
    let (capture, heldout) = cameras(params.image_size)?;
    Ok(SceneFile {
        format: FORMAT.to_owned(),
        version: VERSION,
        fps: params.fps,
        frames: params.frames,
        mesh: MESH_TEMPLATE.to_owned(),
        image: IMAGE_TEMPLATE.to_owned(),
        labels_uv: Some(LABELS_TEMPLATE.to_owned()),
        image_relit: Some(RELIT_TEMPLATE.to_owned()),
        capture_cameras: capture.iter().map(|c| c.name.clone()).collect(),
        cameras: capture
            .iter()
            .chain(&heldout)
            .map(CameraDesc::from_camera)
            .collect(),
        materials: MATERIALS
            .iter()
            .map(|&(id, name)| MaterialDesc {
                id,
                name: name.to_owned(),
            })
            .collect(),
        lights: Lights {
            capture: light_desc(capture_light()),
            novel: light_desc(novel_light()),
        },
    })
}

/// The largest [`SampleParams::drift`] whose slide stays fold-free over
/// `frames` frames (infinite for one frame, which never slides).
///
/// The proxy's texture coordinates land on `st + offset(st)` at each
/// frame. The bound keeps the symmetric part of that warp's Jacobian
/// positive-definite, its smallest eigenvalue at least 0.1, at every
/// surface point of every part: such a warp is one-to-one and keeps its
/// orientation, so no label folds over another. The offsets grow with the
/// frame and linearly with the scale, so the last frame decides: about 3.6
/// for 60 frames, 2.05 for 120, 1.3 for very long sequences, where the
/// drift saturates.
#[must_use]
pub fn max_drift_scale(frames: usize) -> f32 {
    figure::drift::max_scale(frames.saturating_sub(1))
}

fn validate(params: &SampleParams) -> Result<(), SampleError> {
    let bad = |m: String| Err(SampleError::Invalid(m));
    if params.frames == 0 {
        return bad("frames must be at least 1".into());
    }
    // 10 000 frames is over five minutes at 30 fps: more is a typo.
    if params.frames > 10_000 {
        return bad(format!("{} frames is more than 10000", params.frames));
    }
    if !(1..=8192).contains(&params.image_size) {
        return bad(format!(
            "image_size {} is not in 1..=8192",
            params.image_size
        ));
    }
    if !(1..=8192).contains(&params.uv_size) {
        return bad(format!("uv_size {} is not in 1..=8192", params.uv_size));
    }
    if !(params.fps.is_finite() && params.fps > 0.0) {
        return bad(format!("fps {} must be positive", params.fps));
    }
    Ok(())
}

fn path_of(
    dir: &Path,
    template: &str,
    frame: usize,
    camera: Option<&str>,
) -> Result<PathBuf, SampleError> {
    Ok(dir.join(expand_template(template, frame, camera)?))
}

fn write_png(path: &Path, rgba: &[u8], size: u32) -> Result<(), SampleError> {
    let bytes = encode_png(rgba, size, size).map_err(|e| io_err(path)(std::io::Error::other(e)))?;
    std::fs::write(path, bytes).map_err(io_err(path))
}

fn write_mesh(
    path: &Path,
    header: &str,
    positions: &[Vec3],
    fig: &Figure,
) -> Result<(), SampleError> {
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let mut w = std::io::BufWriter::new(file);
    write_obj(&mut w, header, positions, fig.topology()).map_err(io_err(path))?;
    w.flush().map_err(io_err(path))
}

/// Writes the built-in sample into `dir` (created if needed), calling
/// `progress(done_frames, total_frames)` as frames complete.
pub fn write_sample(
    dir: &Path,
    params: &SampleParams,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<(), SampleError> {
    write_sample_cancellable(dir, params, progress, &AtomicBool::new(false))
}

/// [`write_sample`] that stops with [`SampleError::Cancelled`] soon after
/// `cancel` becomes true (files written so far stay).
pub fn write_sample_cancellable(
    dir: &Path,
    params: &SampleParams,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> Result<(), SampleError> {
    validate(params)?;
    let fig = Figure::for_sample(params)?;
    let scene = scene_file(params)?;
    let (capture, heldout) = cameras(params.image_size)?;
    let frames = params.frames;

    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    // Folders come from the templates, so changing a template cannot leave one out.
    let mut files = vec![
        path_of(dir, MESH_TEMPLATE, 0, None)?,
        path_of(dir, LABELS_TEMPLATE, 0, None)?,
    ];
    for c in capture.iter().chain(&heldout) {
        files.push(path_of(dir, IMAGE_TEMPLATE, 0, Some(&c.name))?);
    }
    for c in &heldout {
        files.push(path_of(dir, RELIT_TEMPLATE, 0, Some(&c.name))?);
    }
    for f in files.iter().filter_map(|f| f.parent()) {
        std::fs::create_dir_all(f).map_err(io_err(f))?;
    }
    let json_path = dir.join("scene.json");
    let json = serde_json::to_vec_pretty(&scene)
        .map_err(|e| io_err(&json_path)(std::io::Error::other(e)))?;
    std::fs::write(&json_path, json).map_err(io_err(&json_path))?;

    progress(0, frames);
    // The exact mesh's labels never change: render them once and copy.
    let first_labels = path_of(dir, LABELS_TEMPLATE, 0, None)?;
    if !params.proxy {
        write_label_png(&first_labels, &label_map(&fig, fig.uv_st(), params.uv_size))?;
    }

    let done = AtomicUsize::new(0);
    let (l_cap, l_nov) = (capture_light(), novel_light());
    let views: Vec<(&Camera, bool)> = capture
        .iter()
        .map(|c| (c, false))
        .chain(heldout.iter().map(|c| (c, true)))
        .collect();
    (0..frames).into_par_iter().try_for_each(|frame| {
        if cancel.load(Ordering::Relaxed) {
            return Err(SampleError::Cancelled);
        }
        let truth = fig.positions(frame, frames);
        let normals = vertex_normals(&truth, &fig.topology().tris);

        let mesh_path = path_of(dir, MESH_TEMPLATE, frame, None)?;
        let (written, kind) = if params.proxy {
            (
                fig.proxy_positions(frame, frames),
                "tracked proxy (slides over the true surface)",
            )
        } else {
            (truth.clone(), "exact surface")
        };
        let mut header = format!("fvv-samples built-in figure, frame {frame} of {frames}, {kind}");
        // Only settings away from the defaults are named, so a default
        // sample's files stay as they always were.
        if params.proxy && params.drift != 1.0 {
            header.push_str(&format!(", drift scale {}", params.drift));
        }
        if params.turn_degrees != 0.0 {
            header.push_str(&format!(", turning {} degrees", params.turn_degrees));
        }
        write_mesh(&mesh_path, &header, &written, &fig)?;

        let labels_path = path_of(dir, LABELS_TEMPLATE, frame, None)?;
        if params.proxy {
            let map = label_map(&fig, &fig.proxy_uv_st(frame), params.uv_size);
            write_label_png(&labels_path, &map)?;
        } else if frame > 0 {
            std::fs::copy(&first_labels, &labels_path).map_err(io_err(&labels_path))?;
        }

        let tris = &fig.topology().tris;
        let (sm_cap, sm_nov) = rayon::join(
            || ShadowMap::new(&truth, tris, l_cap, ShadowParams::default()),
            || ShadowMap::new(&truth, tris, l_nov, ShadowParams::default()),
        );
        let capture_only = [Light {
            dir: l_cap,
            shadow: &sm_cap,
        }];
        let both = [
            Light {
                dir: l_cap,
                shadow: &sm_cap,
            },
            Light {
                dir: l_nov,
                shadow: &sm_nov,
            },
        ];
        views.par_iter().try_for_each(|&(cam, held_out)| {
            if cancel.load(Ordering::Relaxed) {
                return Err(SampleError::Cancelled);
            }
            // Images always show the true surface, proxy or not.
            let lights: &[Light<'_>] = if held_out { &both } else { &capture_only };
            let imgs = render_view(&fig, &truth, &normals, cam, lights);
            let templates = [IMAGE_TEMPLATE, RELIT_TEMPLATE];
            for (img, template) in imgs.iter().zip(templates) {
                let path = path_of(dir, template, frame, Some(&cam.name))?;
                write_png(&path, img, params.image_size)?;
            }
            Ok(())
        })?;
        let d = done.fetch_add(1, Ordering::Relaxed) + 1;
        progress(d, frames);
        Ok(())
    })
}

#[cfg(test)]
mod tests;
