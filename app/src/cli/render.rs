//! `fvv render`: one view of one frame from the layers, from a scene
//! camera (with PSNR against its photograph) or a free viewpoint.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use glam::Vec3;

use fvv_core::camera::Camera;
use fvv_core::layer_files;
use fvv_core::metrics::{MaskParams, psnr};
use fvv_core::render::{BlendMode, RenderParams, ViewGeometry, render_view};

use super::{BlendArgs, open_sequence_with, sequence_params};

/// `fvv render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Scene folder or its scene.json.
    pub scene: PathBuf,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Frame index.
    #[arg(long, default_value_t = 0)]
    pub frame: usize,
    /// Render from this scene camera (its photograph, if any, is used to report PSNR).
    #[arg(long, conflicts_with = "eye")]
    pub camera: Option<String>,
    /// Free viewpoint: eye position x,y,z (metres).
    #[arg(long, value_parser = parse_vec3, requires = "target")]
    pub eye: Option<Vec3>,
    /// Free viewpoint: point looked at, x,y,z.
    #[arg(long, value_parser = parse_vec3)]
    pub target: Option<Vec3>,
    /// Free viewpoint image width.
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    /// Free viewpoint image height.
    #[arg(long, default_value_t = 600)]
    pub height: u32,
    /// Free viewpoint vertical field of view, degrees.
    #[arg(long, default_value_t = 40.0)]
    pub fov: f32,
    /// Prebuilt layers (from `fvv layers`); built for this frame if absent.
    #[arg(long)]
    pub layers_dir: Option<PathBuf>,
    /// Layers used (λ); all available if absent.
    #[arg(long)]
    pub layers: Option<usize>,
    /// UV size when building layers here.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Best camera only (top layer), the baseline.
    #[arg(long)]
    pub best_camera: bool,
    /// Blending.
    #[command(flatten)]
    pub blend: BlendArgs,
    /// Move each frame's proxy so its outlines follow the photographs'
    /// first (silhouette consistency; frames whose outlines already agree
    /// are left as they are).
    #[arg(long)]
    pub refine_silhouettes: bool,
    /// Samples per pixel side (odd): edge pixels are shaded per sample,
    /// the others once; 1 = off; 0 = match the capture photographs (3 where
    /// their silhouettes are anti-aliased, else 1).
    #[arg(long, default_value_t = 0)]
    pub samples: u32,
}

fn parse_vec3(s: &str) -> Result<Vec3, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f32>()
                .map_err(|_| format!("`{t}` is not a number"))
        })
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vec3::new(x, y, z)),
        _ => Err("expected three finite numbers x,y,z".into()),
    }
}

pub(super) fn run(a: &RenderArgs) -> Result<()> {
    let seq = open_sequence_with(&a.scene, sequence_params(a.refine_silhouettes))?;
    let scene = seq.scene();
    let positions = seq.positions(a.frame)?;
    let (view_cam, cam_index) = match (&a.camera, a.eye, a.target) {
        (Some(name), _, _) => {
            let Some(i) = scene.camera_index(name) else {
                let names: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
                bail!(
                    "no camera `{name}` in the scene; it has {}",
                    names.join(", ")
                );
            };
            (scene.cameras[i].clone(), Some(i))
        }
        (None, Some(eye), Some(target)) => (
            Camera::look_at("free", a.width, a.height, a.fov.to_radians(), eye, target)
                .context("free viewpoint")?,
            None,
        ),
        _ => bail!("give --camera NAME, or --eye x,y,z with --target x,y,z"),
    };
    let stack = match &a.layers_dir {
        Some(dir) => {
            let m = layer_files::read_manifest(dir)?;
            if m.cameras != seq.camera_names() {
                bail!(
                    "{}: layers were built for cameras {:?}, the scene has {:?}",
                    dir.display(),
                    m.cameras,
                    scene.file.capture_cameras
                );
            }
            layer_files::read_stack(dir, a.frame, &m)?
        }
        None => {
            let images = seq.capture_images(a.frame)?;
            seq.build_stack_from(a.uv_size, seq.params().layer.layers, &positions, &images)?
        }
    };
    let params = RenderParams {
        layers: a.layers.unwrap_or(usize::MAX),
        mode: if a.best_camera {
            BlendMode::BestCamera
        } else {
            BlendMode::Blend
        },
        ..a.blend.render_params()
    };
    let t = Instant::now();
    let samples = match a.samples {
        0 => fvv_core::eval::auto_samples(&seq.capture_images(a.frame)?),
        n => n,
    };
    let geom = ViewGeometry::with_samples(&view_cam, &scene.topology, &positions, samples)?;
    let img = render_view(&geom, &stack, seq.cameras(), &params)?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    img.to_rgba8()
        .save(&a.out)
        .with_context(|| format!("writing {}", a.out.display()))?;
    print!(
        "wrote {} ({}x{}, {ms:.1} ms)",
        a.out.display(),
        img.width,
        img.height
    );
    if let Some(i) = cam_index {
        let photo = scene.load_image(i, a.frame)?;
        if let Some(p) = psnr(&photo, &img, &MaskParams::default())? {
            print!(
                ", PSNR {p:.2} dB against {}",
                scene.image_path(i, a.frame)?.display()
            );
        }
    }
    println!();
    Ok(())
}
