//! `fvv bench`: the speed and accuracy reports of [`crate::report`].

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, ValueEnum};
use serde::Serialize;

use crate::report::{flow, propagation, speed};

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
}

/// `fvv bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// What to time.
    pub what: BenchWhat,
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
    /// Where `bench propagate` and `bench flow` write their files
    /// (default out/bench-propagate, out/bench-flow).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Timed runs per preset of `bench flow` (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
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
    match a.what {
        BenchWhat::Layers => show(&speed::layers(&speed_params)?, a.json),
        BenchWhat::Render => show(&speed::render(&speed_params)?, a.json),
        BenchWhat::Propagate => {
            let out = a
                .out
                .clone()
                .unwrap_or_else(|| super::default_out("bench-propagate"));
            let r = propagation::bench(a.frames.max(2), a.uv_size, &out)?;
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
    }
}
