//! Data safety: a process killed (SIGKILL, as `kill -9`) in the middle of
//! saving a project leaves the last committed save loadable and intact.
//!
//! The test runs this test binary again as a child that saves versions 1,
//! 2, 3, … of a project as fast as it can, each changing some frames (so
//! saves are incremental, as in the studio) and printing the version once
//! its save returned. The parent kills it at seeded random moments and
//! checks that the project on disk is exactly version k or k + 1, where k
//! is the last version the child reported (the save in flight may have
//! committed before its line was printed).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

use fvv_core::labels::LabelMap;
use fvv_core::project::{self, MaterialEntry, ProjectData, Settings, Slot, ViewState};
use fvv_core::rng::Rng;

const FRAMES: usize = 8;
const SIZE: u32 = 192;
const CHILD_ENV: &str = "FVV_KILL_SAVE_DIR";

/// Version `v` of the project: frame f's map depends on v / (f + 1), so
/// every save changes frame 0 and fewer of the later ones; the version is
/// recorded in the brush radius.
fn version(v: u32) -> ProjectData {
    let labels = (0..FRAMES)
        .map(|f| {
            let mut r = Rng::new(u64::from(v / (f as u32 + 1)) * 31 + f as u64);
            let mut m = LabelMap::new(SIZE, SIZE);
            for id in &mut m.ids {
                *id = if r.next_f32() < 0.5 { 1 } else { 2 };
            }
            (f, (Arc::new(m), f == 0))
        })
        .collect::<BTreeMap<_, _>>();
    ProjectData {
        relight: Default::default(),
        scene: "../scene".into(),
        uv_size: SIZE,
        materials: (1..=2)
            .map(|id| MaterialEntry {
                id,
                name: format!("m{id}"),
                colour: [id * 90, 40, 40],
                visible: true,
                locked: false,
            })
            .collect(),
        labels,
        confidence: Default::default(),
        settings: Settings {
            brush_radius: v as f32,
            ..Settings::default()
        },
        view: ViewState::default(),
    }
}

/// The child: saves versions 1, 2, … into the folder named by the
/// environment until killed. Only run by `saves_survive_kill`.
#[test]
#[ignore = "the child process of saves_survive_kill"]
fn child_saves_until_killed() {
    let Some(dir) = std::env::var_os(CHILD_ENV) else {
        return;
    };
    let dir = Path::new(&dir);
    for v in 1.. {
        project::save(dir, &version(v), Slot::Main).expect("save");
        println!("saved {v}");
    }
}

#[test]
fn saves_survive_kill() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let exe = std::env::current_exe().expect("test binary");
    let mut rng = Rng::new(9);
    for trial in 0..12 {
        let dir = tmp.path().join(format!("p{trial}"));
        project::save(&dir, &version(0), Slot::Main).expect("version 0");
        let mut child = Command::new(&exe)
            .args([
                "--exact",
                "child_saves_until_killed",
                "--ignored",
                "--nocapture",
            ])
            .env(CHILD_ENV, &dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("child");
        let last = Arc::new(AtomicI64::new(0));
        let seen = last.clone();
        let out = child.stdout.take().expect("stdout");
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if let Some(v) = line.strip_prefix("saved ").and_then(|v| v.parse().ok()) {
                    seen.store(v, Ordering::SeqCst);
                }
            }
        });
        // Wait for the first saves, then kill at a random moment.
        let t = std::time::Instant::now();
        while last.load(Ordering::SeqCst) < 2 && t.elapsed() < Duration::from_secs(30) {
            std::thread::sleep(Duration::from_millis(2));
        }
        std::thread::sleep(Duration::from_millis(1 + rng.below(120) as u64));
        child.kill().expect("kill");
        child.wait().expect("reaped");
        reader.join().expect("reader");
        let k = last.load(Ordering::SeqCst);
        assert!(k >= 2, "trial {trial}: the child saved nothing");
        let on_disk = project::load(&dir, Slot::Main)
            .unwrap_or_else(|e| panic!("trial {trial}: not loadable after kill -9: {e}"));
        let v = on_disk.settings.brush_radius as i64;
        assert!(
            v == k || v == k + 1,
            "trial {trial}: version {v}, last reported {k}"
        );
        assert!(
            on_disk == version(v as u32),
            "trial {trial}: version {v} is not intact"
        );
        // The next save cleans up what the kill left and loads again.
        project::save(&dir, &version(1000), Slot::Main).expect("save after kill");
        assert!(project::load(&dir, Slot::Main).expect("loads") == version(1000));
    }
}
