//! Data safety: a process killed (SIGKILL, as `kill -9`) in the middle of
//! an export never leaves a damaged or partial package at the package's
//! path: what is there is the previous complete export, intact.
//!
//! The test runs this test binary again as a child that exports versions
//! 1, 2, 3, … of a package to the same path (each version a different
//! frame rate, so the manifest says which one is on disk), printing the
//! version once its export returned. The parent kills it at seeded random
//! moments and checks that the package at the path opens, verifies in
//! full, and is version k or k + 1 where k is the last version reported.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

use fvv_core::progress::Progress;
use fvv_core::rng::Rng;
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_export::{LayeredParams, export_layered};
use fvv_package::Package;
use fvv_package::container::partial_path;

const CHILD_ENV: &str = "FVV_KILL_EXPORT_DIR";
const UV: u32 = 64;

/// Version `v`'s parameters: its frame rate names it.
fn params(v: u32) -> LayeredParams {
    LayeredParams {
        uv_size: UV,
        layers: 2,
        frame_rate: 10.0 + v as f32,
        ..LayeredParams::default()
    }
}

fn version_on_disk(pkg: &Path) -> Result<i64, String> {
    let mut p = Package::open(pkg).map_err(|e| format!("does not open: {e}"))?;
    p.verify().map_err(|e| format!("does not verify: {e}"))?;
    Ok((p.manifest().frame_rate - 10.0).round() as i64)
}

/// The child: exports versions 1, 2, … of the scene in the folder the
/// environment names until killed. Only run by `exports_survive_kill`.
#[test]
#[ignore = "the child process of exports_survive_kill"]
fn child_exports_until_killed() {
    let Some(dir) = std::env::var_os(CHILD_ENV) else {
        return;
    };
    let dir = Path::new(&dir);
    let seq = Sequence::open(&dir.join("scene"), SequenceParams::default()).expect("scene");
    for v in 1.. {
        export_layered(&seq, &dir.join("take.fvvpkg"), &params(v), &Progress::new())
            .expect("export")
            .expect("not cancelled");
        println!("exported {v}");
    }
}

#[test]
fn exports_survive_kill() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let sample = fvv_samples::SampleParams {
        frames: 3,
        image_size: 96,
        uv_size: UV,
        ..Default::default()
    };
    fvv_samples::write_sample(&tmp.path().join("scene"), &sample, &|_, _| {}).expect("sample");
    let seq = Sequence::open(&tmp.path().join("scene"), SequenceParams::default()).expect("scene");
    let pkg = tmp.path().join("take.fvvpkg");
    export_layered(&seq, &pkg, &params(0), &Progress::new())
        .expect("version 0")
        .expect("not cancelled");
    let exe = std::env::current_exe().expect("test binary");
    let mut rng = Rng::new(11);
    let mut previous = 0;
    let mut mid_write = 0;
    for trial in 0..10 {
        let mut child = Command::new(&exe)
            .args([
                "--exact",
                "child_exports_until_killed",
                "--ignored",
                "--nocapture",
            ])
            .env(CHILD_ENV, tmp.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("child");
        let last = Arc::new(AtomicI64::new(0));
        let seen = last.clone();
        let out = child.stdout.take().expect("stdout");
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if let Some(v) = line.strip_prefix("exported ").and_then(|v| v.parse().ok()) {
                    seen.store(v, Ordering::SeqCst);
                }
            }
        });
        // Kill some children before their first export completes, the
        // rest at a random moment after one.
        let wait_for = if trial % 3 == 0 { 0 } else { 1 };
        let t = std::time::Instant::now();
        while last.load(Ordering::SeqCst) < wait_for && t.elapsed() < Duration::from_secs(60) {
            std::thread::sleep(Duration::from_millis(2));
        }
        std::thread::sleep(Duration::from_millis(1 + rng.below(150) as u64));
        child.kill().expect("kill");
        child.wait().expect("reaped");
        reader.join().expect("reader");
        let k = last.load(Ordering::SeqCst);
        assert!(k >= wait_for, "trial {trial}: the child exported nothing");
        // A partial file left behind: this kill landed in the middle of
        // writing a package.
        mid_write += usize::from(partial_path(&pkg).exists());
        let v = version_on_disk(&pkg)
            .unwrap_or_else(|e| panic!("trial {trial}: after kill -9 the package {e}"));
        let allowed = if k == 0 { [previous, 1] } else { [k, k + 1] };
        assert!(
            allowed.contains(&v),
            "trial {trial}: version {v} on disk, last reported {k}, before it {previous}"
        );
        previous = v;
    }
    assert!(
        mid_write >= 3,
        "only {mid_write} of 10 kills landed mid-write"
    );
    // An export after the kills cleans up what they left and reads back.
    export_layered(&seq, &pkg, &params(1000), &Progress::new())
        .expect("export after kills")
        .expect("not cancelled");
    assert_eq!(version_on_disk(&pkg), Ok(1000));
}
