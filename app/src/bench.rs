//! `fvv bench`: wall-clock cost of the hot paths on the built-in sample,
//! each beside a baseline measured in the same run (one thread, and for
//! rendering the best-camera path), so the ratios survive a noisy machine.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;

use fvv_core::camera::Camera;
use fvv_core::layers::{LayerParams, UvAtlas, build_layers};
use fvv_core::render::{BlendMode, RenderParams, ViewGeometry, render_view};
use fvv_core::scene::Scene;

use crate::cli::{BenchArgs, BenchWhat, load_capture, write_sample};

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

/// Runs one benchmark and prints its report.
pub fn run(a: &BenchArgs) -> Result<()> {
    if a.what == BenchWhat::Flow {
        let out = a.out.as_deref().unwrap_or(Path::new("out/bench-flow"));
        crate::flowbench::run(a.uv_size, a.runs, out, a.json)?;
        return Ok(());
    }
    if a.what == BenchWhat::Propagate {
        let out = a.out.as_deref().unwrap_or(Path::new("out/bench-propagate"));
        let r = crate::propagate::bench(a.frames.max(2), a.uv_size, out)?;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&r)?);
        }
        return Ok(());
    }
    let dir = tempfile::tempdir().context("temporary folder")?;
    let frames = a.frames.max(1);
    // Label maps are not timed; keep them small so setup is quick.
    write_sample(dir.path(), frames, a.image_size, 256, false)?;
    let scene = Scene::open(dir.path())?;
    let cams: Vec<Camera> = scene
        .capture
        .iter()
        .map(|&i| scene.cameras[i].clone())
        .collect();
    let data: Vec<_> = (0..frames)
        .map(|f| Ok((scene.load_positions(f)?, load_capture(&scene, f)?)))
        .collect::<Result<_>>()?;
    let t = Instant::now();
    let atlas = UvAtlas::new(&scene.topology, a.uv_size, 8)?;
    let atlas_ms = t.elapsed().as_secs_f64() * 1e3;
    let lp = LayerParams::default();
    let threads = rayon::current_num_threads();
    let json = match a.what {
        BenchWhat::Layers => {
            let build = |i: &mut usize| -> Result<()> {
                let (p, imgs) = &data[*i % frames];
                *i += 1;
                build_layers(&atlas, &scene.topology, p, &cams, imgs, &lp)?;
                Ok(())
            };
            // Warm-up: first-touch page faults and table initialisation.
            build(&mut 0)?;
            let mut i = 0;
            let par = ms_per(frames, &mut || build(&mut i))?;
            let mut j = 0;
            let single = one_thread(|| ms_per(frames, &mut || build(&mut j)))??;
            serde_json::json!({
                "bench": "layers",
                "uv_size": a.uv_size,
                "cameras": cams.len(),
                "image_size": a.image_size,
                "layers": lp.layers,
                "frames": frames,
                "threads": threads,
                "ms_per_frame": par,
                "ms_per_frame_1_thread": single,
                "speedup": single / par,
                "atlas_ms_once": atlas_ms,
            })
        }
        BenchWhat::Render => {
            let stacks: Vec<_> = data
                .iter()
                .map(|(p, imgs)| build_layers(&atlas, &scene.topology, p, &cams, imgs, &lp))
                .collect::<Result<_, _>>()?;
            let cam = Camera::look_at(
                "bench",
                a.width,
                a.height,
                40f32.to_radians(),
                Vec3::new(2.2, 1.6, 2.4),
                Vec3::new(0.0, 0.95, 0.0),
            )?;
            let draw = |i: &mut usize, mode: BlendMode| -> Result<()> {
                let f = *i % frames;
                *i += 1;
                let geom = ViewGeometry::new(&cam, &scene.topology, &data[f].0)?;
                render_view(
                    &geom,
                    &stacks[f],
                    &cams,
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
            serde_json::json!({
                "bench": "render",
                "width": a.width,
                "height": a.height,
                "uv_size": a.uv_size,
                "k": 3,
                "frames": frames,
                "threads": threads,
                "ms_per_frame": blend,
                "ms_per_frame_best_camera": best,
                "ms_per_frame_1_thread": single,
                "speedup": single / blend,
            })
        }
        BenchWhat::Propagate | BenchWhat::Flow => return Ok(()),
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        let o = json.as_object().cloned().unwrap_or_default();
        for (k, v) in o {
            println!("{k:>24}: {v}");
        }
    }
    Ok(())
}
