//! `fvv bench layers|render`: wall-clock cost of layer building and of
//! rendering on the built-in sample, each beside a baseline measured in
//! the same run (one thread, and for rendering the best-camera path), so
//! the ratios survive a noisy machine.

use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;
use serde::Serialize;

use fvv_core::camera::Camera;
use fvv_core::render::{BlendMode, RenderParams, ViewGeometry, render_view};
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_core::texture::LinearImage;

use crate::console::{sample_params, write_sample};

/// What the speed benchmark measures on.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedParams {
    /// UV texture size.
    pub uv_size: u32,
    /// Capture image size of the generated sample.
    pub image_size: u32,
    /// Frames timed.
    pub frames: usize,
    /// Render width.
    pub width: u32,
    /// Render height.
    pub height: u32,
}

/// Layer building, per frame.
#[derive(Debug, Clone, Serialize)]
pub struct LayersSpeed {
    /// Always "layers".
    pub bench: &'static str,
    /// UV texture size.
    pub uv_size: u32,
    /// Capture cameras.
    pub cameras: usize,
    /// Capture image size.
    pub image_size: u32,
    /// λ built.
    pub layers: usize,
    /// Frames timed.
    pub frames: usize,
    /// Threads of the pool.
    pub threads: usize,
    /// ms per frame on every thread.
    pub ms_per_frame: f64,
    /// ms per frame on one thread.
    pub ms_per_frame_1_thread: f64,
    /// One thread's time over all threads'.
    pub speedup: f64,
    /// Building the atlas, once.
    pub atlas_ms_once: f64,
}

/// Rendering one free view, per frame.
#[derive(Debug, Clone, Serialize)]
pub struct RenderSpeed {
    /// Always "render".
    pub bench: &'static str,
    /// Render width.
    pub width: u32,
    /// Render height.
    pub height: u32,
    /// UV texture size.
    pub uv_size: u32,
    /// Cameras blended.
    pub k: usize,
    /// Frames timed.
    pub frames: usize,
    /// Threads of the pool.
    pub threads: usize,
    /// ms per frame blending k cameras.
    pub ms_per_frame: f64,
    /// ms per frame of the best-camera baseline.
    pub ms_per_frame_best_camera: f64,
    /// ms per frame blending, on one thread.
    pub ms_per_frame_1_thread: f64,
    /// One thread's time over all threads'.
    pub speedup: f64,
}

fn one_thread<T: Send>(f: impl FnOnce() -> T + Send) -> Result<T> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("thread pool")?;
    Ok(pool.install(f))
}

fn ms_per(n: usize, f: &mut dyn FnMut() -> Result<()>) -> Result<f64> {
    let t = Instant::now();
    for _ in 0..n {
        f()?;
    }
    Ok(t.elapsed().as_secs_f64() * 1e3 / n.max(1) as f64)
}

/// A temporary sample with its frames loaded, so only the work is timed.
struct Bench {
    _dir: tempfile::TempDir,
    seq: Sequence,
    data: Vec<(Vec<Vec3>, Vec<LinearImage>)>,
}

fn setup(p: &SpeedParams) -> Result<Bench> {
    let dir = tempfile::tempdir().context("temporary folder")?;
    // Label maps are not timed; keep them small so setup is quick.
    write_sample(
        dir.path(),
        &sample_params(p.frames.max(1), p.image_size, 256, false),
    )?;
    let seq = Sequence::open(dir.path(), SequenceParams::default())?;
    let data = (0..seq.frames())
        .map(|f| Ok((seq.positions(f)?, seq.capture_images(f)?)))
        .collect::<Result<_>>()?;
    Ok(Bench {
        _dir: dir,
        seq,
        data,
    })
}

/// Times layer building.
pub fn layers(p: &SpeedParams) -> Result<LayersSpeed> {
    let b = setup(p)?;
    let frames = b.data.len();
    let t = Instant::now();
    b.seq.atlas(p.uv_size)?;
    let atlas_ms = t.elapsed().as_secs_f64() * 1e3;
    let layers = b.seq.params().layer.layers;
    let build = |i: &mut usize| -> Result<()> {
        let (pos, imgs) = &b.data[*i % frames];
        *i += 1;
        b.seq.build_stack_from(p.uv_size, layers, pos, imgs)?;
        Ok(())
    };
    // Warm-up: first-touch page faults and table initialisation.
    build(&mut 0)?;
    let mut i = 0;
    let par = ms_per(frames, &mut || build(&mut i))?;
    let mut j = 0;
    let single = one_thread(|| ms_per(frames, &mut || build(&mut j)))??;
    Ok(LayersSpeed {
        bench: "layers",
        uv_size: p.uv_size,
        cameras: b.seq.cameras().len(),
        image_size: p.image_size,
        layers,
        frames,
        threads: rayon::current_num_threads(),
        ms_per_frame: par,
        ms_per_frame_1_thread: single,
        speedup: single / par,
        atlas_ms_once: atlas_ms,
    })
}

/// Times rendering an 800×600 (or as asked) free view.
pub fn render(p: &SpeedParams) -> Result<RenderSpeed> {
    let b = setup(p)?;
    let frames = b.data.len();
    let layers = b.seq.params().layer.layers;
    let stacks: Vec<_> = b
        .data
        .iter()
        .map(|(pos, imgs)| b.seq.build_stack_from(p.uv_size, layers, pos, imgs))
        .collect::<Result<_, _>>()?;
    let cam = Camera::look_at(
        "bench",
        p.width,
        p.height,
        40f32.to_radians(),
        Vec3::new(2.2, 1.6, 2.4),
        Vec3::new(0.0, 0.95, 0.0),
    )?;
    let topo = &b.seq.scene().topology;
    let draw = |i: &mut usize, mode: BlendMode| -> Result<()> {
        let f = *i % frames;
        *i += 1;
        let geom = ViewGeometry::new(&cam, topo, &b.data[f].0)?;
        render_view(
            &geom,
            &stacks[f],
            b.seq.cameras(),
            &RenderParams {
                mode,
                ..Default::default()
            },
        )?;
        Ok(())
    };
    draw(&mut 0, BlendMode::Blend)?;
    let mut i = 0;
    let blend = ms_per(frames, &mut || draw(&mut i, BlendMode::Blend))?;
    let mut j = 0;
    let best = ms_per(frames, &mut || draw(&mut j, BlendMode::BestCamera))?;
    let mut k = 0;
    let single = one_thread(|| ms_per(frames, &mut || draw(&mut k, BlendMode::Blend)))??;
    Ok(RenderSpeed {
        bench: "render",
        width: p.width,
        height: p.height,
        uv_size: p.uv_size,
        k: RenderParams::default().k,
        frames,
        threads: rayon::current_num_threads(),
        ms_per_frame: blend,
        ms_per_frame_best_camera: best,
        ms_per_frame_1_thread: single,
        speedup: single / blend,
    })
}
