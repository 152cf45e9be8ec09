//! `fvv play`: a layered package through the embedded player
//! (`fvv-player`). Headless (`--headless`), it renders frames for a camera
//! on a software or hardware adapter, optionally writes them as PNGs, and
//! reports frame times, streaming costs and peak memory; otherwise it opens
//! a window with an orbit camera, play/pause and a scrub bar.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use serde::Serialize;

use fvv_core::camera::Camera;
use fvv_player::stream::{FrameStream, PackageInfo};
use fvv_player::{
    LAYERED_TARGET_FORMAT, Player, PlayerError, RelitPlayer, ShowStats, relight::read_rgba8,
};

use super::export::frame_range;

/// Which wgpu backend the player runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    /// wgpu's choice (`WGPU_BACKEND` if set).
    Auto,
    /// Vulkan (lavapipe where there is no GPU).
    Vulkan,
    /// GL / GLES (llvmpipe where there is no GPU), the phones' API.
    Gl,
}

/// Which of a package's modes `fvv play` draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PlayMode {
    /// Layered where the package has it, else relit.
    Auto,
    /// View-dependent layers (Eq. 1).
    Layered,
    /// Relit under the package's lights (Eq. 2).
    Relit,
}

/// The player of the mode drawn.
pub(super) enum AnyPlayer {
    /// Eq. 1 from the layers.
    Layered(Box<Player>),
    /// Eq. 2 from the material and detail maps.
    Relit(Box<RelitPlayer>),
}

impl AnyPlayer {
    pub(super) fn open(
        device: &wgpu::Device,
        path: &Path,
        ring: usize,
        mode: PlayMode,
        upload: UploadArg,
        backdrop: bool,
    ) -> Result<Self> {
        let relit = match mode {
            PlayMode::Layered => false,
            PlayMode::Relit => true,
            PlayMode::Auto => {
                let p = fvv_package::Package::open(path)
                    .with_context(|| format!("opening {}", path.display()))?;
                !p.manifest().modes.layered
            }
        };
        Ok(if relit {
            let mut p = RelitPlayer::open(device, path, ring)
                .with_context(|| format!("opening {}", path.display()))?;
            if backdrop {
                p.set_backdrop(Some(p.default_backdrop()));
            }
            Self::Relit(Box::new(p))
        } else {
            Self::Layered(Box::new(
                Player::open_with(device, path, ring, upload.upload())
                    .with_context(|| format!("opening {}", path.display()))?,
            ))
        })
    }

    pub(super) fn info(&self) -> &PackageInfo {
        match self {
            Self::Layered(p) => p.info(),
            Self::Relit(p) => p.info(),
        }
    }

    pub(super) fn cameras(&self) -> &[Camera] {
        match self {
            Self::Layered(p) => p.cameras(),
            Self::Relit(p) => p.cameras(),
        }
    }

    pub(super) fn stream(&self) -> &FrameStream {
        match self {
            Self::Layered(p) => p.stream(),
            Self::Relit(p) => p.stream(),
        }
    }

    pub(super) fn shown(&self) -> Option<u32> {
        match self {
            Self::Layered(p) => p.shown(),
            Self::Relit(p) => p.shown(),
        }
    }

    /// What is drawn and how the textures reach the GPU.
    pub(super) fn describe(&self) -> String {
        match self {
            Self::Layered(p) => format!("layered, {:?}", p.upload()),
            Self::Relit(_) => "relit".into(),
        }
    }

    pub(super) fn show(
        &mut self,
        queue: &wgpu::Queue,
        frame: u32,
        wait: Duration,
    ) -> Result<Option<ShowStats>, PlayerError> {
        match self {
            Self::Layered(p) => p.show(queue, frame, wait),
            Self::Relit(p) => p.show(queue, frame, wait),
        }
    }

    pub(super) fn encode(
        &mut self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        viewer: &Camera,
        target: &wgpu::TextureView,
    ) -> Result<(), PlayerError> {
        match self {
            Self::Layered(p) => p.encode(queue, encoder, viewer, target),
            Self::Relit(p) => p.encode(queue, encoder, viewer, target),
        }
    }
}

/// How `fvv play` uploads layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum UploadArg {
    /// Native where the device samples the package's format, else decoded.
    Auto,
    /// The package's format as stored (refused where the device lacks it).
    Native,
    /// RGBA8 decoded on the loading thread.
    Decoded,
}

impl UploadArg {
    /// The player's choice for this flag.
    pub(super) fn upload(self) -> Option<fvv_player::formats::Upload> {
        use fvv_player::formats::Upload;
        match self {
            Self::Auto => None,
            // The format is filled in by the player from the package.
            Self::Native => Some(Upload::Native(wgpu::TextureFormat::Rgba8UnormSrgb)),
            Self::Decoded => Some(Upload::Decoded),
        }
    }
}

/// `fvv play`.
#[derive(Debug, Args)]
pub struct PlayArgs {
    /// The package.
    pub package: PathBuf,
    /// Render without a window.
    #[arg(long)]
    pub headless: bool,
    /// View from this camera: one of the package's capture cameras, or of
    /// `--scene`'s (e.g. a held-out one). Default: a novel view between the
    /// first two capture cameras at `--width`×`--height`.
    #[arg(long)]
    pub camera: Option<String>,
    /// A scene folder whose cameras `--camera` may also name.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Frames `a..b` (default: all).
    #[arg(long)]
    pub frames: Option<String>,
    /// Write each rendered frame as `<out>/<camera>_<frame>.png`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Width of the default view.
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    /// Height of the default view.
    #[arg(long, default_value_t = 600)]
    pub height: u32,
    /// Frames the stream loads ahead.
    #[arg(long, default_value_t = 4)]
    pub ring: usize,
    /// Play the frame range this many times (headless).
    #[arg(long, default_value_t = 1)]
    pub loops: usize,
    /// The wgpu backend.
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// Which of the package's modes to draw.
    #[arg(long, value_enum, default_value_t = PlayMode::Auto)]
    pub mode: PlayMode,
    /// Relit: draw the figure alone, without the sky and the floor that
    /// takes its shadow.
    #[arg(long)]
    pub no_backdrop: bool,
    /// How the layers reach the GPU: the package's format where the
    /// device samples it (auto), always that (native), or RGBA8 decoded on
    /// the loading thread (decoded; often faster on software rasterisers,
    /// which decode compressed textures at every fetch).
    #[arg(long, value_enum, default_value_t = UploadArg::Auto)]
    pub upload: UploadArg,
    /// Print one JSON object (headless).
    #[arg(long)]
    pub json: bool,
    /// Layered: draw with 4× multisampling (anti-aliased silhouettes),
    /// where the device supports it; the window's *Anti-alias* toggle
    /// starts on.
    #[arg(long)]
    pub msaa: bool,
}

/// Distribution of a per-frame cost, milliseconds.
#[derive(Debug, Serialize)]
struct Spread {
    mean: f64,
    p50: f64,
    p90: f64,
    p99: f64,
    max: f64,
}

impl Spread {
    fn of(mut v: Vec<f64>) -> Self {
        v.sort_by(f64::total_cmp);
        let n = v.len().max(1);
        let at = |q: f64| {
            v.get(((n - 1) as f64 * q).round() as usize)
                .copied()
                .unwrap_or(0.0)
        };
        Self {
            mean: v.iter().sum::<f64>() / n as f64,
            p50: at(0.5),
            p90: at(0.9),
            p99: at(0.99),
            max: v.last().copied().unwrap_or(0.0),
        }
    }
}

/// What a headless run measured (`fvv play --headless --json`).
#[derive(Debug, Serialize)]
struct PlayReport {
    package: String,
    adapter: String,
    /// How the layers reached the GPU: the package's format sampled
    /// natively, or RGBA8 decoded on the loading thread.
    upload: String,
    camera: String,
    width: u32,
    height: u32,
    frames_rendered: usize,
    frame_count: u32,
    ring: usize,
    /// Draw + GPU completion per frame (the frame already uploaded).
    render_ms: Spread,
    /// Frames per second the render times allow.
    fps: f64,
    /// Reading, checking and decoding a frame on the loading thread.
    load_ms: Spread,
    /// Waiting for the loader on the render thread.
    wait_ms: Spread,
    /// Queue writes of a frame's mesh and layers.
    upload_ms: Spread,
    /// Bytes read from the package per frame.
    bytes_read_per_frame: f64,
    /// Bytes the ring held at the end.
    ring_bytes: usize,
    /// Peak resident memory of the process (Linux `VmHWM`), bytes.
    peak_rss_bytes: Option<u64>,
    pngs: usize,
}

fn headless_device(backend: BackendArg) -> Result<(wgpu::Device, wgpu::Queue, String, bool)> {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    match backend {
        BackendArg::Auto => {}
        BackendArg::Vulkan => desc.backends = wgpu::Backends::VULKAN,
        BackendArg::Gl => desc.backends = wgpu::Backends::GL,
    }
    let instance = wgpu::Instance::new(desc);
    let adapter = pollster::block_on(
        instance.request_adapter(&wgpu::RequestAdapterOptions::default()),
    )
    .context("no graphics adapter: install Mesa's software drivers (Debian: mesa-vulkan-drivers libvulkan1, or libegl1 libgl1-mesa-dri for GL)")?;
    let info = adapter.get_info();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_limits:
            wgpu::Limits::downlevel_webgl2_defaults().using_resolution(adapter.limits()),
        required_features: fvv_player::formats::compression_features(adapter.features()),
        ..Default::default()
    }))
    .context("no device under the WebGL2 limits")?;
    let msaa = fvv_player::layered::msaa_supported(&adapter);
    Ok((
        device,
        queue,
        format!("{} ({:?})", info.name, info.backend),
        msaa,
    ))
}

/// The viewer: a named camera, or a novel view between the first two
/// capture cameras, aimed at the figure's quantisation box centre.
pub(super) fn viewer(player: &AnyPlayer, a: &PlayArgs) -> Result<Camera> {
    if let Some(name) = &a.camera {
        if let Some(c) = player.cameras().iter().find(|c| &c.name == name) {
            return Ok(c.clone());
        }
        if let Some(dir) = &a.scene {
            let seq = super::open_sequence(dir)?;
            if let Some(c) = seq.scene().cameras.iter().find(|c| &c.name == name) {
                return Ok(c.clone());
            }
        }
        let names: Vec<&str> = player.cameras().iter().map(|c| c.name.as_str()).collect();
        bail!(
            "no camera {name} in the package ({}){}",
            names.join(", "),
            if a.scene.is_some() {
                " or the scene"
            } else {
                "; --scene <dir> adds the scene's"
            }
        );
    }
    let b = player.info().manifest.geometry.bounds;
    let target = (b.min + b.max) * 0.5;
    let cams = player.cameras();
    let (c0, c1) = (cams[0].centre(), cams[1 % cams.len()].centre());
    let r = 0.5 * (c0.distance(target) + c1.distance(target));
    let dir = ((c0 - target).normalize_or_zero() + (c1 - target).normalize_or_zero())
        .normalize_or(glam::Vec3::Z);
    let fov = 2.0 * (0.5 * cams[0].height as f32 / cams[0].fy).atan();
    Ok(Camera::look_at(
        "novel",
        a.width,
        a.height,
        fov,
        target + dir * r,
        target,
    )?)
}

pub(super) fn run(a: &PlayArgs) -> Result<()> {
    if !a.headless {
        return super::play_window::run(a);
    }
    let (device, queue, adapter, msaa) = headless_device(a.backend)?;
    let mut player = AnyPlayer::open(
        &device,
        &a.package,
        a.ring,
        a.mode,
        a.upload,
        !a.no_backdrop,
    )?;
    if a.msaa {
        match &mut player {
            AnyPlayer::Layered(p) if msaa => p.set_samples(fvv_player::layered::MSAA_SAMPLES)?,
            AnyPlayer::Layered(_) => bail!("{adapter} cannot multisample the player's target"),
            AnyPlayer::Relit(_) => bail!("--msaa applies to layered playback"),
        }
    }
    let count = player.info().manifest.frame_count as usize;
    let frames = a
        .frames
        .as_deref()
        .map(frame_range)
        .transpose()?
        .unwrap_or(0..count);
    if frames.end > count {
        bail!("--frames {frames:?} of a package of {count} frames");
    }
    let cam = viewer(&player, a)?;
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    }
    let target = device.create_texture(&wgpu::TextureDescriptor {
        label: Some("play_target"),
        size: wgpu::Extent3d {
            width: cam.width,
            height: cam.height,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: LAYERED_TARGET_FORMAT,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        view_formats: &[],
    });
    let view = target.create_view(&wgpu::TextureViewDescriptor::default());
    let (mut render, mut load, mut wait, mut upload) = (vec![], vec![], vec![], vec![]);
    let (mut bytes, mut pngs) = (0u64, 0usize);
    for _ in 0..a.loops.max(1) {
        for f in frames.clone() {
            let s = player
                .show(&queue, f as u32, Duration::from_secs(120))?
                .with_context(|| format!("frame {f} did not load in 120 s"))?;
            load.push(s.load_ms);
            wait.push(s.wait_ms);
            upload.push(s.upload_ms);
            bytes += s.bytes_read;
            let t = Instant::now();
            let mut enc =
                device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
            player.encode(&queue, &mut enc, &cam, &view)?;
            queue.submit([enc.finish()]);
            device
                .poll(wgpu::PollType::wait_indefinitely())
                .context("waiting for the GPU")?;
            render.push(t.elapsed().as_secs_f64() * 1e3);
            if let Some(out) = &a.out {
                let rgba = read_rgba8(&device, &queue, &target)?;
                let path = out.join(format!("{}_{f:04}.png", cam.name));
                save_png(&path, cam.width, cam.height, rgba)?;
                pngs += 1;
            }
        }
    }
    let n = render.len();
    let report = PlayReport {
        package: a.package.display().to_string(),
        adapter,
        upload: player.describe(),
        camera: cam.name.clone(),
        width: cam.width,
        height: cam.height,
        frames_rendered: n,
        frame_count: player.info().manifest.frame_count,
        ring: a.ring,
        fps: 1e3 / Spread::of(render.clone()).mean.max(1e-9),
        render_ms: Spread::of(render),
        load_ms: Spread::of(load),
        wait_ms: Spread::of(wait),
        upload_ms: Spread::of(upload),
        bytes_read_per_frame: bytes as f64 / n.max(1) as f64,
        ring_bytes: player.stream().resident_bytes(),
        peak_rss_bytes: crate::report::peak_rss_bytes(),
        pngs,
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{}: {n} frames of {} at {}x{} on {} ({}): render {:.1} ms mean, p90 {:.1}, p99 {:.1} ({:.1} fps); load {:.1} ms, upload {:.1} ms, wait {:.1} ms per frame; peak RSS {}",
            report.package,
            report.camera,
            report.width,
            report.height,
            report.adapter,
            report.upload,
            report.render_ms.mean,
            report.render_ms.p90,
            report.render_ms.p99,
            report.fps,
            report.load_ms.mean,
            report.upload_ms.mean,
            report.wait_ms.mean,
            report
                .peak_rss_bytes
                .map_or("?".into(), |b| format!("{:.1} MB", b as f64 / 1e6)),
        );
        if pngs > 0 {
            println!(
                "{pngs} PNGs in {}",
                a.out
                    .as_deref()
                    .map_or(String::new(), |p| p.display().to_string())
            );
        }
    }
    Ok(())
}

fn save_png(path: &Path, width: u32, height: u32, rgba: Vec<u8>) -> Result<()> {
    let img = image::RgbaImage::from_raw(width, height, rgba).context("readback size")?;
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
