//! The suite's peers (OpenCV's DIS flow and GaussianBlur through the
//! repository's scripts, Debian's astcenc) and its player stage, each run
//! as another process.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

use super::{MB, Peer, PeerRow, Plan, PlayerRun};
use crate::report::encoders;

/// The repository's copy of a peer script, where this binary was built
/// from a checkout.
fn script(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel);
    p.is_file().then_some(p)
}

/// A Python that imports cv2, or why there is none.
fn opencv_python(python: Option<&Path>) -> std::result::Result<PathBuf, String> {
    let py = python.map_or_else(|| PathBuf::from("python3"), Path::to_path_buf);
    match Command::new(&py).args(["-c", "import cv2, numpy"]).output() {
        Ok(o) if o.status.success() => Ok(py),
        Ok(_) => Err(format!(
            "{} cannot import cv2 and numpy (pip install opencv-python-headless numpy; or --python)",
            py.display()
        )),
        Err(e) => Err(format!("{} does not run: {e}", py.display())),
    }
}

/// Runs a command, failing with its stderr's tail.
fn run_checked(cmd: &mut Command) -> Result<std::process::Output> {
    let out = cmd.output().with_context(|| format!("running {cmd:?}"))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let lines: Vec<&str> = err.lines().collect();
        let tail = &lines[lines.len().saturating_sub(5)..];
        bail!("{cmd:?} failed ({}): {}", out.status, tail.join(" | "));
    }
    Ok(out)
}

/// A peer measured by `measure`, or reported missing with the reason.
pub(super) fn peer(
    name: &str,
    stage: &str,
    size: u32,
    measure: impl FnOnce() -> Result<Vec<PeerRow>>,
) -> Peer {
    let (missing, rows) = match measure() {
        Ok(rows) => (None, rows),
        Err(e) => (Some(format!("{e:#}")), Vec::new()),
    };
    Peer {
        name: name.into(),
        stage: stage.into(),
        size,
        missing,
        rows,
    }
}

/// Python with OpenCV, or the reason there is none as an error.
fn need_python(python: Option<&Path>) -> Result<PathBuf> {
    opencv_python(python).map_err(anyhow::Error::msg)
}

fn need_script(rel: &str) -> Result<PathBuf> {
    script(rel).with_context(|| format!("{rel} is not beside this build"))
}

fn f64_at(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or(f64::NAN)
}

/// `scripts/opencv_dis.py` on the pair the flow bench wrote in `dir`.
pub(super) fn opencv_dis(python: Option<&Path>, dir: &Path, runs: usize) -> Result<Vec<PeerRow>> {
    let py = need_python(python)?;
    run_checked(
        Command::new(py)
            .arg(need_script("scripts/opencv_dis.py")?)
            .arg(dir)
            .args(["--runs", &runs.to_string()]),
    )?;
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("opencv.json"))?)?;
    Ok(v["presets"]
        .as_array()
        .context("opencv.json has no presets")?
        .iter()
        .map(|p| PeerRow {
            setting: p["preset"].as_str().unwrap_or("?").to_string(),
            ours_ms: f64_at(p, "ours_ms"),
            peer_ms: f64_at(p, "opencv_ms"),
            time_ratio: f64_at(p, "time_ratio"),
            ours_error: p["ours_epe"].as_f64(),
            peer_error: p["opencv_epe"].as_f64(),
            error_unit: "EPE texels".into(),
        })
        .collect())
}

/// `tests/benches/cv2_gaussian.py` on the labels the filter bench wrote.
pub(super) fn opencv_gaussian(
    python: Option<&Path>,
    dir: &Path,
    size: u32,
    plan: &Plan,
) -> Result<Vec<PeerRow>> {
    let py = need_python(python)?;
    let json = dir.join("cv2.json");
    let sigmas: Vec<String> = plan.sigmas.iter().map(f32::to_string).collect();
    run_checked(
        Command::new(py)
            .arg(need_script("tests/benches/cv2_gaussian.py")?)
            .arg("--from")
            .arg(dir)
            .args(["--size", &size.to_string()])
            .args(["--sigmas", &sigmas.join(",")])
            .args(["--runs", &plan.runs.to_string()])
            .arg("--json")
            .arg(&json),
    )?;
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json)?)?;
    Ok(v["rows"]
        .as_array()
        .context("cv2.json has no rows")?
        .iter()
        .map(|r| PeerRow {
            setting: format!("fast σ{}", r["sigma"]),
            ours_ms: f64_at(r, "ours_ms"),
            peer_ms: f64_at(r, "cv2_masked_ms"),
            time_ratio: f64_at(r, "time_ratio"),
            ours_error: None,
            peer_error: None,
            error_unit: String::new(),
        })
        .collect())
}

/// The astcenc command line tool (Debian's `astcenc` package; other
/// builds name it by instruction set).
fn astcenc_binary() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    [
        "astcenc",
        "astcenc-avx2",
        "astcenc-sse4.1",
        "astcenc-sse2",
        "astcenc-neon",
    ]
    .iter()
    .flat_map(|n| std::env::split_paths(&path).map(move |d| d.join(n)))
    .find(|p| p.is_file())
}

/// PSNR of `b` against `a` (RGB of RGBA8) over `mask`.
fn masked_psnr(a: &[u8], b: &[u8], mask: &[u8]) -> f64 {
    let (mut sum, mut n) = (0.0f64, 0u64);
    for ((pa, pb), &m) in a.chunks_exact(4).zip(b.chunks_exact(4)).zip(mask) {
        if m > 127 {
            for c in 0..3 {
                sum += (f64::from(pa[c]) - f64::from(pb[c])).powi(2);
            }
            n += 3;
        }
    }
    fvv_export::metrics::psnr_from(sum, n)
}

/// astcenc on layer 0 at each ASTC block size we measured, medium quality,
/// on as many threads as ours; its time is the coding time it prints.
pub(super) fn astcenc(dir: &Path, ours: &encoders::EncodersReport) -> Result<Vec<PeerRow>> {
    let bin = astcenc_binary().context("no astcenc on PATH (Debian: apt install astcenc)")?;
    let layer = dir.join(encoders::LAYER0_PNG);
    let src = image::open(&layer)?.to_rgba8();
    let mask = image::open(dir.join(encoders::LAYER0_SCORED_PNG))?.to_luma8();
    let mut rows = Vec::new();
    for r in ours
        .rows
        .iter()
        .filter(|r| r.format.starts_with("astc") && r.design == "rgb+lossless-map")
    {
        let block = r.format.trim_start_matches("astc");
        let back = dir.join(format!("astcenc_{block}.png"));
        let out = run_checked(Command::new(&bin).arg("-tl").arg(&layer).arg(&back).args([
            block,
            "-medium",
            "-j",
            &ours.threads.to_string(),
        ]))?;
        let text = String::from_utf8_lossy(&out.stdout);
        let coding_s = text
            .lines()
            .find(|l| l.trim_start().starts_with("Coding time"))
            .and_then(|l| l.split(':').nth(1))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse::<f64>().ok())
            .context("astcenc printed no coding time")?;
        let decoded = image::open(&back)?.to_rgba8();
        rows.push(PeerRow {
            setting: r.format.to_string(),
            ours_ms: r.encode_ms,
            peer_ms: coding_s * 1e3,
            time_ratio: r.encode_ms / (coding_s * 1e3),
            ours_error: r.psnr_layers_db.first().copied(),
            peer_error: Some(masked_psnr(src.as_raw(), decoded.as_raw(), mask.as_raw())),
            error_unit: "PSNR dB, layer 0".into(),
        });
    }
    Ok(rows)
}

/// Exports the sample in `dir` as `format` and plays it headless, each a
/// child `fvv` process, so the player's memory is its own.
pub(super) fn player(fvv: &Path, dir: &Path, size: u32, format: &str) -> Result<PlayerRun> {
    let pkg = dir.join(format!("{format}.fvvpkg"));
    run_checked(
        Command::new(fvv)
            .arg("export")
            .arg(dir.join("sample"))
            .arg("--out")
            .arg(&pkg)
            .args(["--format", format, "--uv-size", &size.to_string()]),
    )?;
    let out = run_checked(Command::new(fvv).arg("play").arg(&pkg).args([
        "--headless",
        "--json",
        "--loops",
        "2",
    ]))?;
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).context("fvv play --json printed no JSON")?;
    let q = |k: &str, q: &str| f64_at(&v[k], q);
    let bytes = std::fs::metadata(&pkg)?.len();
    let frames = v["frame_count"].as_f64().unwrap_or(1.0).max(1.0);
    Ok(PlayerRun {
        format: format.into(),
        size,
        package_bytes: bytes,
        mb_per_10s: bytes as f64 / frames * 300.0 / MB,
        upload: v["upload"].as_str().unwrap_or("").to_string(),
        adapter: v["adapter"].as_str().unwrap_or("").to_string(),
        render_ms: [
            q("render_ms", "mean"),
            q("render_ms", "p50"),
            q("render_ms", "p90"),
            q("render_ms", "p99"),
        ],
        fps: f64_at(&v, "fps"),
        load_ms: q("load_ms", "mean"),
        upload_ms: q("upload_ms", "mean"),
        peak_rss_mb: v["peak_rss_bytes"].as_f64().map(|b| b / MB),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masked_psnr_counts_only_masked_texels() {
        let a = [10, 10, 10, 255, 0, 0, 0, 255];
        let b = [12, 10, 10, 255, 200, 0, 0, 255];
        // Only the first texel: squared error 4 over 3 samples.
        let p = masked_psnr(&a, &b, &[255, 0]);
        let want = 10.0 * (255.0f64 * 255.0 / (4.0 / 3.0)).log10();
        assert!((p - want).abs() < 1e-9, "{p} vs {want}");
    }
}
