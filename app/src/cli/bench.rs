//! `fvv bench`: the speed and accuracy reports of [`crate::report`].

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use serde::Serialize;

use crate::report::{encoders, filters, flow, propagation, speed, suite, views};

/// What `fvv bench` measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchWhat {
    /// Layer building per frame.
    Layers,
    /// Rendering one free view per frame.
    Render,
    /// Label propagation on the sample with drift, per preset, scored.
    Propagate,
    /// DIS flow per preset on a sample texture under a known warp: time and endpoint error.
    Flow,
    /// Detail-map filters (direct, fast, FFT, with and without the seam
    /// fill) per cutoff σ on the sample's exact albedo: time and error.
    Filters,
    /// Texture encoders for package export (BC7, ETC2, ASTC) on frame 0's
    /// λ = 4 layers: time, bits per texel, PSNR, camera-map designs.
    Encoders,
    /// View synthesis per blend rule × samples per pixel × λ on a scene
    /// (`--scene`) or the sample: PSNR with the silhouette band and the
    /// interior apart, against render time of a free view.
    Views,
}

/// A texture format of `fvv bench encoders` (all sRGB).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EncoderFormat {
    /// BC7 (desktop).
    Bc7,
    /// ETC2 RGB.
    Etc2Rgb,
    /// ETC2 RGBA.
    Etc2Rgba,
    /// ASTC 4x4.
    Astc4x4,
    /// ASTC 6x6.
    Astc6x6,
    /// ASTC 8x8.
    Astc8x8,
}

impl From<EncoderFormat> for encoders::Format {
    fn from(f: EncoderFormat) -> Self {
        match f {
            EncoderFormat::Bc7 => encoders::Format::Bc7,
            EncoderFormat::Etc2Rgb => encoders::Format::Etc2Rgb,
            EncoderFormat::Etc2Rgba => encoders::Format::Etc2Rgba,
            EncoderFormat::Astc4x4 => encoders::Format::Astc4x4,
            EncoderFormat::Astc6x6 => encoders::Format::Astc6x6,
            EncoderFormat::Astc8x8 => encoders::Format::Astc8x8,
        }
    }
}

/// A detail filter of `fvv bench filters`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FilterMethod {
    /// Direct 3σ convolution per material (the reference).
    Direct,
    /// The default recursive filter per material.
    Fast,
    /// The paper's whole-image FFT high-pass.
    Fft,
    /// `fast` after the seam-aware gutter fill.
    #[value(name = "fast+seam")]
    FastSeam,
    /// `fft` after the seam-aware gutter fill.
    #[value(name = "fft+seam")]
    FftSeam,
}

impl From<FilterMethod> for filters::Method {
    fn from(m: FilterMethod) -> Self {
        match m {
            FilterMethod::Direct => filters::Method::Direct,
            FilterMethod::Fast => filters::Method::Fast,
            FilterMethod::Fft => filters::Method::Fft,
            FilterMethod::FastSeam => filters::Method::FastSeam,
            FilterMethod::FftSeam => filters::Method::FftSeam,
        }
    }
}

/// `fvv bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// What to time; without it, every stage in one report folder
    /// (`report.md`, `results.json`, `results.csv`, `plots/`).
    pub what: Option<BenchWhat>,
    /// The whole report at small sizes, to prove it still builds (a few
    /// minutes at most).
    #[arg(long)]
    pub quick: bool,
    /// A Python with opencv-python-headless and numpy for the report's
    /// OpenCV peers (default `python3`).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// One stage of the report, as the report runs it in a process of its
    /// own: reads this job file, writes its output beside it.
    #[arg(long, hide = true)]
    pub job: Option<PathBuf>,
    /// UV texture size.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Capture image size of the generated sample.
    #[arg(long, default_value_t = 512)]
    pub image_size: u32,
    /// Frames timed.
    #[arg(long, default_value_t = 5)]
    pub frames: usize,
    /// Render width.
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    /// Render height.
    #[arg(long, default_value_t = 600)]
    pub height: u32,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Where `bench propagate`, `bench flow`, `bench filters` and `bench
    /// encoders` write their files (default out/bench-<what>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Timed runs per preset of `bench flow` and per combination of
    /// `bench filters` (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Atlas sizes of `bench filters`.
    #[arg(long, value_delimiter = ',', default_values_t = [1024, 2048])]
    pub sizes: Vec<u32>,
    /// Cutoffs σ (texels) of `bench filters`.
    #[arg(long, value_delimiter = ',', default_values_t = [2.0, 4.0, 8.0, 16.0, 32.0])]
    pub sigmas: Vec<f32>,
    /// Methods of `bench filters` (default: all).
    #[arg(long, value_delimiter = ',')]
    pub methods: Vec<FilterMethod>,
    /// `bench filters` skips a combination predicted to take longer (s).
    #[arg(long, default_value_t = 10.0)]
    pub budget_s: f64,
    /// Formats of `bench encoders` (default: all).
    #[arg(long, value_delimiter = ',')]
    pub formats: Vec<EncoderFormat>,
    /// Scene folder `bench encoders` and `bench views` read instead of the
    /// built-in sample.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Threads `bench encoders` encodes on.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// `bench views` evaluates every N-th frame.
    #[arg(long, default_value_t = 4)]
    pub frame_step: usize,
    /// Samples per pixel side `bench views` compares.
    #[arg(long, value_delimiter = ',', default_values_t = [1, 3])]
    pub samples: Vec<u32>,
    /// Drift scale of the sample `bench propagate` writes (1 = the
    /// built-in slide; see `fvv sample --drift`).
    #[arg(long, default_value_t = 1.0)]
    pub drift: f32,
    /// Degrees the figure of `bench propagate`'s sample turns over the
    /// sequence under the fixed light (see `fvv sample --turn`).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub turn: f32,
}

fn print_json(v: &impl Serialize) -> Result<()> {
    println!("{}", serde_json::to_string_pretty(v)?);
    Ok(())
}

/// One JSON object, or key: value lines for people.
fn show(v: &impl Serialize, json: bool) -> Result<()> {
    if json {
        return print_json(v);
    }
    if let serde_json::Value::Object(o) = serde_json::to_value(v)? {
        for (k, v) in o {
            println!("{k:>24}: {v}");
        }
    }
    Ok(())
}

pub(super) fn run(a: &BenchArgs) -> Result<()> {
    let speed_params = speed::SpeedParams {
        uv_size: a.uv_size,
        image_size: a.image_size,
        frames: a.frames.max(1),
        width: a.width,
        height: a.height,
    };
    if let Some(file) = &a.job {
        let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
        let job: suite::StageJob = serde_json::from_slice(&bytes)
            .with_context(|| format!("{} is no bench job", file.display()))?;
        let out = suite::run_job(&job)?;
        let dest = file.with_file_name(suite::OUTPUT_FILE);
        return crate::report::write_json(&dest, &out);
    }
    let Some(what) = a.what else {
        let out = a.out.clone().unwrap_or_else(|| super::default_out("bench"));
        let p = suite::SuiteParams {
            plan: if a.quick {
                suite::Plan::quick()
            } else {
                suite::Plan::full()
            },
            python: a.python.clone(),
            fvv: std::env::current_exe().context("the path of this executable")?,
        };
        let r = suite::run(&p, &out)?;
        if a.json {
            return print_json(&r);
        }
        let failed = r.stages.iter().filter(|s| s.failed.is_some()).count();
        println!(
            "wrote {} ({} settings, {} plots, {failed} failed stages) in {:.0} s",
            out.join("report.md").display(),
            r.rows.len(),
            r.plots.len(),
            r.wall_s
        );
        return Ok(());
    };
    if a.quick {
        bail!("--quick applies to the whole report (fvv bench --quick), not to one stage");
    }
    match what {
        BenchWhat::Layers => show(&speed::layers(&speed_params)?, a.json),
        BenchWhat::Render => show(&speed::render(&speed_params)?, a.json),
        BenchWhat::Propagate => {
            let out = a
                .out
                .clone()
                .unwrap_or_else(|| super::default_out("bench-propagate"));
            let sample = propagation::BenchSample {
                frames: a.frames.max(2),
                image_size: a.image_size,
                uv_size: a.uv_size,
                drift: a.drift,
                turn_degrees: a.turn,
            };
            let r = propagation::bench(&sample, &out)?;
            if a.json {
                print_json(&r)
            } else {
                print!("{}", propagation::table(&r));
                Ok(())
            }
        }
        BenchWhat::Flow => {
            let out = a
                .out
                .clone()
                .unwrap_or_else(|| super::default_out("bench-flow"));
            let r = flow::run(a.uv_size, a.runs, &out)?;
            if a.json {
                print_json(&r)
            } else {
                flow::print(&r, &out);
                Ok(())
            }
        }
        BenchWhat::Filters => {
            let out = a
                .out
                .clone()
                .unwrap_or_else(|| super::default_out("bench-filters"));
            let methods = if a.methods.is_empty() {
                filters::Method::ALL.to_vec()
            } else {
                a.methods.iter().map(|&m| m.into()).collect()
            };
            let p = filters::FiltersParams {
                sizes: a.sizes.clone(),
                sigmas: a.sigmas.clone(),
                methods,
                runs: a.runs,
                budget_s: a.budget_s,
            };
            let r = filters::run(&p, &out)?;
            if a.json {
                print_json(&r)
            } else {
                print!("{}", filters::table(&r));
                println!("\nwrote {}", out.display());
                Ok(())
            }
        }
        BenchWhat::Views => {
            let out = a
                .out
                .clone()
                .unwrap_or_else(|| super::default_out("bench-views"));
            let p = views::ViewsParams {
                scene: a.scene.clone(),
                sample_frames: a.frames.max(1),
                image_size: a.image_size,
                frame_step: a.frame_step,
                uv_size: a.uv_size,
                layers_max: 4,
                samples: a.samples.clone(),
                width: a.width,
                height: a.height,
                runs: a.runs,
            };
            let r = views::run(&p, &out)?;
            if a.json {
                print_json(&r)
            } else {
                print!("{}", views::table(&r));
                println!("\nwrote {}", out.display());
                Ok(())
            }
        }
        BenchWhat::Encoders => {
            let out = a
                .out
                .clone()
                .unwrap_or_else(|| super::default_out("bench-encoders"));
            let formats = if a.formats.is_empty() {
                encoders::Format::ALL.to_vec()
            } else {
                a.formats.iter().map(|&f| f.into()).collect()
            };
            let p = encoders::EncodersParams {
                uv_size: a.uv_size,
                formats,
                scene: a.scene.clone(),
                threads: a.threads,
                effort: fvv_export::Effort::default(),
            };
            let r = encoders::run(&p, &out)?;
            if a.json {
                print_json(&r)
            } else {
                print!("{}", encoders::table(&r));
                println!("\nwrote {}", out.display());
                Ok(())
            }
        }
    }
}
