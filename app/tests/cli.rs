//! The command line as scripts use it: subcommands, exit codes, `--json`
//! fields, and clear errors on bad input.

use std::path::Path;
use std::process::Command;

fn fvv(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_fvv"))
        .args(args)
        .output()
        .expect("fvv runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn sample(dir: &Path, extra: &[&str]) {
    let d = dir.to_str().expect("utf8 path");
    let mut args = vec![
        "sample",
        d,
        "--frames",
        "3",
        "--image-size",
        "160",
        "--uv-size",
        "256",
    ];
    args.extend_from_slice(extra);
    let (ok, _, err) = fvv(&args);
    assert!(ok, "sample failed: {err}");
}

/// `fvv propagate <scene> --keyframe 0=<key> --out <out> <extra…>`.
fn propagate(scene: &Path, key: &Path, out: &Path, extra: &[&str]) -> (bool, String, String) {
    let keyframe = format!("0={}", key.display());
    let mut args = vec![
        "propagate",
        scene.to_str().expect("utf8"),
        "--keyframe",
        &keyframe,
        "--out",
        out.to_str().expect("utf8"),
    ];
    args.extend_from_slice(extra);
    fvv(&args)
}

#[test]
fn eval_json_carries_the_contract_fields() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scene = tmp.path().join("s");
    sample(&scene, &[]);
    let (ok, out, err) = fvv(&[
        "eval",
        scene.to_str().expect("utf8"),
        "--json",
        "--uv-size",
        "256",
        "--frame-step",
        "2",
    ]);
    assert!(ok, "eval failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("stdout is one JSON object");
    let cap = v["capture"]["psnr_avg"].as_f64().expect("capture.psnr_avg");
    let held = v["heldout"]["psnr_avg"].as_f64().expect("heldout.psnr_avg");
    assert!(cap > 20.0 && cap < 100.0, "{cap}");
    assert!(held > 15.0 && held <= cap + 1.0, "{held} vs {cap}");
    let layers = v["layers"].as_u64().expect("layers");
    assert!((1..=4).contains(&layers));
    let table = v["per_layers"].as_array().expect("per_layers");
    assert_eq!(table.len(), 4);
    for (i, row) in table.iter().enumerate() {
        assert_eq!(row["layers"].as_u64(), Some(i as u64 + 1));
        assert!(row["heldout"]["psnr_avg"].as_f64().is_some());
    }
    assert!(v["best_camera"]["capture"]["psnr_avg"].as_f64().is_some());
    assert_eq!(
        v["frames"].as_array().map(Vec::len),
        Some(2),
        "frames 0 and 2"
    );
    assert_eq!(v["capture"]["per_frame"].as_array().map(Vec::len), Some(2));
    // Where the error is: the default rule, samples matched to the sample's
    // hard-edged photographs, and the pooled PSNR between band and interior.
    assert_eq!(v["blend"].as_str(), Some("natural"));
    assert_eq!(v["samples"].as_u64(), Some(1));
    for group in ["capture", "heldout"] {
        let b = &v["breakdown"][group];
        let (all, band, interior) = (
            b["psnr"].as_f64().expect("psnr"),
            b["band"].as_f64().expect("band"),
            b["interior"].as_f64().expect("interior"),
        );
        assert!(band < interior, "{group}: band {band} interior {interior}");
        assert!(
            band <= all && all <= interior,
            "{group}: {band} {all} {interior}"
        );
        let share = b["band_share"].as_f64().expect("band_share");
        assert!(share > 0.0 && share < 1.0, "{share}");
        let materials = b["per_material"].as_array().expect("per_material");
        assert!(materials.len() >= 3, "{materials:?}");
        let total: f64 = materials.iter().filter_map(|m| m["share"].as_f64()).sum();
        assert!((total - 1.0).abs() < 1e-9, "{total}");
    }
    let cams = v["breakdown"]["per_camera"].as_array().expect("per_camera");
    assert_eq!(cams.len(), 16, "8 capture and 8 held-out cameras");
    assert!(
        v["per_layers"][0]["breakdown"]["heldout"]["band"]
            .as_f64()
            .is_some()
    );
    assert!(
        v["best_camera_breakdown"]["heldout"]["psnr"]
            .as_f64()
            .is_some()
    );

    // The same scene through `fvv bench views`: three rules, its files.
    let out_dir = tmp.path().join("views");
    let (ok, out, err) = fvv(&[
        "bench",
        "views",
        "--scene",
        scene.to_str().expect("utf8"),
        "--uv-size",
        "256",
        "--samples",
        "1",
        "--runs",
        "1",
        "--frame-step",
        "2",
        "--width",
        "160",
        "--height",
        "120",
        "--json",
        "--out",
        out_dir.to_str().expect("utf8"),
    ]);
    assert!(ok, "bench views failed: {err}");
    let b: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    let rows = b["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 3);
    let natural = rows
        .iter()
        .find(|r| r["blend"] == "natural")
        .expect("natural row");
    // The natural row at λ = 4 is the evaluation above.
    let row4 = &natural["per_layers"][3];
    assert!(
        (row4["heldout"].as_f64().expect("held-out")
            - table[3]["heldout"]["psnr_avg"].as_f64().expect("psnr"))
        .abs()
            < 1e-9
    );
    assert!(natural["render_ms"].as_f64().expect("ms") > 0.0);
    for f in ["results.json", "table.md", "plot.png"] {
        assert!(out_dir.join(f).is_file(), "{f}");
    }
}

#[test]
fn layers_then_render_from_files() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scene = tmp.path().join("s");
    sample(&scene, &[]);
    let s = scene.to_str().expect("utf8");
    let out = tmp.path().join("layers");
    let o = out.to_str().expect("utf8");
    let (ok, stdout, err) = fvv(&[
        "layers",
        s,
        "--out",
        o,
        "--layers",
        "2",
        "--uv-size",
        "256",
        "--json",
    ]);
    assert!(ok, "layers failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    assert_eq!(v["layers"].as_u64(), Some(2));
    assert!(out.join("layers.json").exists());
    for f in 0..3 {
        for k in 0..2 {
            let p = out.join(format!("frame_{f:04}/layer_{k}.png"));
            let img = image::open(&p).expect("layer png").to_rgba8();
            assert_eq!(img.dimensions(), (256, 256));
            assert!(
                img.pixels().all(|p| p.0[3] <= 8),
                "camera map names one of 8 cameras"
            );
            assert!(
                img.pixels().filter(|p| p.0[3] != 0).count() > 1000,
                "{}",
                p.display()
            );
        }
    }
    let png = tmp.path().join("r.png");
    let (ok, stdout, err) = fvv(&[
        "render",
        s,
        "--layers-dir",
        o,
        "--frame",
        "1",
        "--camera",
        "nov_03",
        "--out",
        png.to_str().expect("utf8"),
    ]);
    assert!(ok, "render failed: {err}");
    assert!(stdout.contains("PSNR"), "{stdout}");
    let img = image::open(&png).expect("render png").to_rgba8();
    assert_eq!(img.dimensions(), (160, 160));
    assert!(img.pixels().filter(|p| p.0[3] == 255).count() > 500);
    // Free viewpoint at the default 800x600.
    let (ok, _, err) = fvv(&[
        "render",
        s,
        "--layers-dir",
        o,
        "--eye",
        "2,1.5,2",
        "--target",
        "0,0.9,0",
        "--out",
        png.to_str().expect("utf8"),
    ]);
    assert!(ok, "free render failed: {err}");
    assert_eq!(
        image::open(&png).expect("png").to_rgba8().dimensions(),
        (800, 600)
    );
}

#[test]
fn bad_input_gives_clear_errors() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (ok, _, err) = fvv(&["eval", tmp.path().join("missing").to_str().expect("utf8")]);
    assert!(!ok);
    assert!(err.contains("scene.json"), "{err}");
    let scene = tmp.path().join("s");
    sample(&scene, &[]);
    let s = scene.to_str().expect("utf8");
    let (ok, _, err) = fvv(&["render", s, "--camera", "nope", "--out", "x.png"]);
    assert!(
        !ok && err.contains("no camera `nope`") && err.contains("cap_00"),
        "{err}"
    );
    let (ok, _, err) = fvv(&["layers", s, "--out", "x", "--layers", "0"]);
    assert!(!ok && err.contains("auto"), "{err}");
    // A frame whose mesh lost a face names the file and the difference.
    let obj = scene.join("meshes/frame_0002.obj");
    let text = std::fs::read_to_string(&obj).expect("obj");
    let cut: String = text
        .lines()
        .filter(|l| !l.starts_with("f "))
        .chain(text.lines().filter(|l| l.starts_with("f ")).skip(1))
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&obj, cut).expect("write");
    let (ok, _, err) = fvv(&["eval", s, "--uv-size", "64"]);
    assert!(
        !ok && err.contains("frame_0002.obj") && err.contains("face count"),
        "{err}"
    );
}

/// One unreadable mesh does not sink the sequence: every other frame is
/// built, the failure is named, the exit is non-zero and the folder says
/// it is incomplete; once the mesh is fixed, a rerun builds only that
/// frame and completes the folder.
#[test]
fn layers_build_every_good_frame_and_resume() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scene = tmp.path().join("s");
    sample(&scene, &[]);
    let s = scene.to_str().expect("utf8");
    let out = tmp.path().join("layers");
    let o = out.to_str().expect("utf8");
    let obj = scene.join("meshes/frame_0001.obj");
    let good = std::fs::read(&obj).expect("obj");
    std::fs::write(&obj, b"v 0 0\nf 1 2 99\n").expect("break the mesh");
    let args = [
        "layers",
        s,
        "--out",
        o,
        "--uv-size",
        "64",
        "--layers",
        "2",
        "--json",
    ];
    let (ok, stdout, err) = fvv(&args);
    assert!(!ok, "a failed frame is a failed run");
    assert!(
        err.contains("frame 1") && err.contains("frame_0001.obj"),
        "{err}"
    );
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json still printed");
    assert_eq!(v["complete"], false);
    assert_eq!(v["failed"][0]["frame"], 1);
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("layers.json")).expect("manifest"))
            .expect("json");
    assert_eq!(m["complete"], false);
    let frames = m["frames"].as_array().expect("frames").len();
    assert!(frames >= 2, "the good frames are there: {m}");
    assert!(out.join("frame_0000/layer_1.png").exists());
    assert!(!out.join("frame_0001").exists());
    let before = std::fs::metadata(out.join("frame_0000/layer_0.png"))
        .and_then(|m| m.modified())
        .expect("mtime");

    std::fs::write(&obj, good).expect("fix the mesh");
    let (ok, stdout, err) = fvv(&args);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    assert_eq!(v["complete"], true);
    assert_eq!(v["built"], 1, "only the missing frame is built: {v}");
    assert_eq!(v["kept"], v["frames"].as_u64().expect("frames") - 1);
    let after = std::fs::metadata(out.join("frame_0000/layer_0.png"))
        .and_then(|m| m.modified())
        .expect("mtime");
    assert_eq!(before, after, "kept frames are not rewritten");
    assert!(out.join("frame_0001/layer_1.png").exists());
}

#[test]
fn propagate_writes_every_frame_and_scores_the_contract_fields() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scene = tmp.path().join("s");
    sample(&scene, &["--proxy"]);
    let out = tmp.path().join("labels");
    let key = scene.join("labels_uv/frame_0000.png");
    let (ok, stdout, err) = propagate(&scene, &key, &out, &["--preset", "fast", "--score"]);
    assert!(ok, "propagate failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("stdout is one JSON object");
    let truth_ids: std::collections::BTreeSet<u8> = fvv_core::labels::read_label_png(&key)
        .expect("key")
        .ids
        .into_iter()
        .collect();
    for f in 0..3 {
        let m = fvv_core::labels::read_label_png(&out.join(format!("frame_{f:04}.png")))
            .expect("a label map per frame");
        assert_eq!((m.width, m.height), (256, 256), "keyframe size");
        assert!(
            m.ids.iter().all(|l| truth_ids.contains(l)),
            "no invented label"
        );
    }
    for method in ["ours", "copy", "hard_warp"] {
        let last = &v[method]["last_frame"];
        let miou = last["miou"].as_f64().expect("miou");
        let bf = last["boundary_f"].as_f64().expect("boundary_f");
        assert!(
            (0.0..=1.0).contains(&miou) && (0.0..=1.0).contains(&bf),
            "{method}"
        );
        assert_eq!(v[method]["per_frame"].as_array().map(Vec::len), Some(3));
        assert!(
            last["per_material"]
                .as_object()
                .is_some_and(|m| m.len() == 5)
        );
    }
    // Three frames of drift barely move the labels: ours stays close to the truth.
    assert!(
        v["ours"]["last_frame"]["miou"].as_f64() > Some(0.97),
        "{}",
        v["ours"]
    );
    assert!(v["ms_per_frame"].as_f64().is_some_and(|m| m > 0.0));
    assert_eq!(v["confidence"].as_array().map(Vec::len), Some(3));
    // The anchor can be set; out of range is refused by name.
    let (ok, stdout, err) = propagate(
        &scene,
        &key,
        &out,
        &["--anchor", "0.8", "--anchor-every", "1", "--score"],
    );
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    assert_eq!(v["anchor"].as_f64().map(|a| (a * 10.0).round()), Some(8.0));
    assert_eq!(v["anchor_every"].as_u64(), Some(1));
    let (ok, _, err) = propagate(&scene, &key, &out, &["--anchor", "2"]);
    assert!(!ok && err.contains("between 0 and 1"), "{err}");

    // No ground truth to score against: a clear error.
    let plain = tmp.path().join("plain");
    sample(&plain, &[]);
    std::fs::remove_dir_all(plain.join("labels_uv")).expect("rm");
    let json = std::fs::read_to_string(plain.join("scene.json")).expect("read");
    let v: serde_json::Value = serde_json::from_str(&json).expect("json");
    let mut o = v.as_object().cloned().expect("object");
    o.remove("labels_uv");
    std::fs::write(
        plain.join("scene.json"),
        serde_json::to_string(&o).expect("json"),
    )
    .expect("write");
    let (ok, _, err) = propagate(&plain, &key, &out, &["--score"]);
    assert!(!ok && err.contains("labels_uv"), "{err}");
}

/// `--top-out` writes the top layers propagation read, one per frame:
/// RGBA8 at the labels' size with the camera map in alpha, the very layer
/// `fvv layers --layers 1` builds at that size.
#[test]
fn propagate_writes_the_top_layers_it_ran_on() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scene = tmp.path().join("s");
    sample(&scene, &["--proxy"]);
    let key = scene.join("labels_uv/frame_0000.png");
    let top = tmp.path().join("top");
    let t = top.to_str().expect("utf8");
    let (ok, _, err) = propagate(
        &scene,
        &key,
        &tmp.path().join("labels"),
        &["--preset", "fast", "--top-out", t],
    );
    assert!(ok, "propagate failed: {err}");
    let layers = tmp.path().join("layers");
    let (ok, _, err) = fvv(&[
        "layers",
        scene.to_str().expect("utf8"),
        "--out",
        layers.to_str().expect("utf8"),
        "--layers",
        "1",
        "--uv-size",
        "256",
    ]);
    assert!(ok, "layers failed: {err}");
    for f in 0..3 {
        let img = image::open(top.join(format!("frame_{f:04}.png")))
            .expect("a top layer per frame")
            .into_rgba8();
        assert_eq!(img.dimensions(), (256, 256));
        let alpha: Vec<u8> = img.pixels().map(|p| p.0[3]).collect();
        assert!(alpha.iter().all(|&a| a <= 8), "camera ids 1..=8 or 0");
        assert!(alpha.iter().filter(|&&a| a > 0).count() > 256 * 256 / 4);
        let built = image::open(layers.join(format!("frame_{f:04}/layer_0.png")))
            .expect("layer")
            .into_rgba8();
        assert!(img == built, "frame {f}: not the layer fvv layers builds");
    }
    assert!(!top.join("frame_0003.png").exists());
}

/// `fvv score` rates a folder of label maps as `propagate --score` does:
/// the truth against itself is perfect, a hand-damaged frame loses exactly
/// what the damage takes, and a missing frame is named.
#[test]
fn score_rates_a_folder_of_labels_against_the_truth() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scene = tmp.path().join("s");
    sample(&scene, &["--proxy"]);
    let s = scene.to_str().expect("utf8");
    let truth = scene.join("labels_uv");
    let (ok, out, err) = fvv(&[
        "score",
        s,
        "--labels",
        truth.to_str().expect("utf8"),
        "--json",
    ]);
    assert!(ok, "score failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    assert_eq!(v["frames"].as_u64(), Some(3));
    assert!(v["scene"].as_str().is_some_and(|n| n.ends_with('s')));
    let scores = &v["scores"];
    assert_eq!(scores["last_frame"]["miou"].as_f64(), Some(1.0));
    assert_eq!(scores["last_frame"]["boundary_f"].as_f64(), Some(1.0));
    assert_eq!(scores["mean"]["miou"].as_f64(), Some(1.0));
    assert_eq!(scores["per_frame"].as_array().map(Vec::len), Some(3));

    // Damage the last frame: every texel of material 2 (hair) called skin
    // (1). Hair's IoU drops to 0, skin's to n1 / (n1 + n2), the other
    // three stay 1; the hairline, a boundary, is gone.
    let damaged = tmp.path().join("damaged");
    std::fs::create_dir_all(&damaged).expect("mkdir");
    for f in 0..3 {
        let name = format!("frame_{f:04}.png");
        std::fs::copy(truth.join(&name), damaged.join(&name)).expect("copy");
    }
    let last_name = "frame_0002.png";
    let mut m = fvv_core::labels::read_label_png(&truth.join(last_name)).expect("truth");
    let n1 = m.ids.iter().filter(|&&l| l == 1).count() as f64;
    let n2 = m.ids.iter().filter(|&&l| l == 2).count() as f64;
    assert!(n1 > 0.0 && n2 > 0.0);
    for l in &mut m.ids {
        if *l == 2 {
            *l = 1;
        }
    }
    fvv_core::labels::write_label_png(&damaged.join(last_name), &m).expect("write");
    let want = (3.0 + n1 / (n1 + n2)) / 5.0;
    let d = damaged.to_str().expect("utf8");
    let (ok, out, err) = fvv(&["score", s, "--labels", d, "--json"]);
    assert!(ok, "score failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    let last = &v["scores"]["last_frame"];
    let miou = last["miou"].as_f64().expect("miou");
    assert!((miou - want).abs() < 1e-12, "{miou} vs {want}");
    assert_eq!(last["per_material"]["2"].as_f64(), Some(0.0));
    assert_eq!(last["per_material"]["3"].as_f64(), Some(1.0));
    assert!(last["boundary_f"].as_f64().is_some_and(|b| b < 1.0));
    let frames = v["scores"]["per_frame"].as_array().expect("per_frame");
    assert_eq!(frames[0]["miou"].as_f64(), Some(1.0));
    assert_eq!(frames[2]["frame"].as_u64(), Some(2));
    let mean = v["scores"]["mean"]["miou"].as_f64().expect("mean");
    assert!((mean - (2.0 + want) / 3.0).abs() < 1e-12, "{mean}");
    // Without --json: the same numbers for people.
    let (ok, out, _) = fvv(&["score", s, "--labels", d]);
    assert!(ok && out.contains(&format!("{want:.4}")), "{out}");

    // A missing frame is named.
    std::fs::remove_file(damaged.join("frame_0001.png")).expect("rm");
    let (ok, _, err) = fvv(&["score", s, "--labels", d]);
    assert!(!ok && err.contains("frame_0001.png"), "{err}");
    // A map of another size than the truth is refused by frame.
    let small = fvv_core::labels::LabelMap::new(8, 8);
    fvv_core::labels::write_label_png(&damaged.join("frame_0001.png"), &small).expect("write");
    let (ok, _, err) = fvv(&["score", s, "--labels", d]);
    assert!(!ok && err.contains("frame 1"), "{err}");
}

/// `fvv bench propagate --drift --turn`: the settings reach the sample,
/// the report and the table's title, and a sample left by a run with
/// other settings is written again rather than reused.
#[test]
fn bench_propagate_writes_its_sample_with_the_settings_asked_for() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("bench");
    let o = out.to_str().expect("utf8");
    let bench = |extra: &[&str]| {
        let mut args = vec![
            "bench",
            "propagate",
            "--frames",
            "3",
            "--uv-size",
            "128",
            "--image-size",
            "64",
            "--out",
            o,
            "--json",
        ];
        args.extend_from_slice(extra);
        let (ok, stdout, err) = fvv(&args);
        assert!(ok, "bench propagate failed: {err}");
        serde_json::from_str::<serde_json::Value>(&stdout).expect("one JSON object")
    };
    let header = || {
        let obj = std::fs::read_to_string(out.join("sample-proxy/meshes/frame_0002.obj"))
            .expect("the sample's mesh");
        obj.lines().next().unwrap_or_default().to_string()
    };
    let v = bench(&["--drift", "2", "--turn", "30"]);
    assert_eq!(v["drift"].as_f64(), Some(2.0));
    assert_eq!(v["turn_degrees"].as_f64(), Some(30.0));
    assert_eq!(v["presets"].as_array().map(Vec::len), Some(3));
    let table = std::fs::read_to_string(out.join("table.md")).expect("table");
    assert!(
        table.starts_with(
            "Propagation on the drifting sample, 3 frames at 128², drift ×2, turning 30°"
        ),
        "{table}"
    );
    assert!(
        header().contains("drift scale 2, turning 30 degrees"),
        "{}",
        header()
    );
    let settings: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("sample-proxy.json")).expect("settings"),
    )
    .expect("json");
    assert_eq!(settings["drift"].as_f64(), Some(2.0));
    // The defaults: today's sample, written again, and a plain title.
    let v = bench(&[]);
    assert_eq!(v["drift"].as_f64(), Some(1.0));
    assert_eq!(v["turn_degrees"].as_f64(), Some(0.0));
    assert!(!header().contains("drift scale"), "{}", header());
    let table = std::fs::read_to_string(out.join("table.md")).expect("table");
    assert!(
        table.starts_with("Propagation on the drifting sample, 3 frames at 128²\n"),
        "{table}"
    );
}

/// `fvv sample --drift` and `--turn`: the drift scale is checked against
/// the fold bound for the frames asked for, and needs `--proxy`.
#[test]
fn sample_drift_and_turn_are_checked() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let d = tmp.path().join("s");
    let d = d.to_str().expect("utf8");
    // Three frames slide very little, so even 100 is fine there; 1000 is not.
    for bad in ["0", "-1", "1000", "nan"] {
        let (ok, _, err) = fvv(&[
            "sample",
            d,
            "--frames",
            "3",
            "--image-size",
            "16",
            "--uv-size",
            "32",
            "--proxy",
            "--drift",
            bad,
        ]);
        assert!(!ok && err.contains("drift scale"), "{bad}: {err}");
    }
    let (ok, _, err) = fvv(&["sample", d, "--drift", "2"]);
    assert!(!ok && err.contains("--proxy"), "{err}");
    let (ok, _, err) = fvv(&[
        "sample",
        d,
        "--frames",
        "2",
        "--image-size",
        "16",
        "--uv-size",
        "32",
        "--turn",
        "-45",
    ]);
    assert!(ok, "{err}");
    let obj = std::fs::read_to_string(tmp.path().join("s/meshes/frame_0001.obj")).expect("obj");
    assert!(obj.contains("turning -45 degrees"), "{}", &obj[..200]);
}

/// The path-traced proxy sequence, when `../shared/data` is present: its
/// tracked mesh slides over the true surface, and propagation must follow
/// the labels better than copying frame 0 (measured: mIoU 0.964 against
/// 0.939 at frame 16; the bounds catch regressions). Its label maps are not
/// square, which the command must take as they are.
#[test]
fn propagate_follows_the_sliding_faerie_proxy() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/faerie-proxy");
    if !dir.join("scene.json").exists() {
        eprintln!("skipping: ../shared/data/faerie-proxy is not present");
        return;
    }
    let tmp = tempfile::tempdir().expect("tempdir");
    let key = dir.join("labels_uv/frame_0000.png");
    let (ok, stdout, err) = propagate(&dir, &key, tmp.path(), &["--preset", "fast", "--score"]);
    assert!(ok, "propagate failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    let last = |m: &str, k: &str| v[m]["last_frame"][k].as_f64().expect("score");
    let (ours, copy) = (last("ours", "miou"), last("copy", "miou"));
    assert!(ours > copy + 0.015, "ours {ours} copy {copy}");
    assert!(last("ours", "boundary_f") > last("copy", "boundary_f"));
    let m = fvv_core::labels::read_label_png(&tmp.path().join("frame_0016.png")).expect("map");
    assert_eq!((m.width, m.height), (220, 193));
}

#[test]
fn export_writes_a_package_and_reports_its_bytes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scene = tmp.path().join("scene");
    sample(&scene, &[]);
    let out = tmp.path().join("take.fvvpkg");
    let (ok, stdout, err) = fvv(&[
        "export",
        scene.to_str().expect("utf8"),
        "--out",
        out.to_str().expect("utf8"),
        "--uv-size",
        "128",
        "--layers",
        "2",
        "--frames",
        "1..3",
        "--format",
        "etc2",
        "--json",
    ]);
    assert!(ok, "export failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    assert_eq!(v["frames"], 2);
    assert_eq!(v["layers"], 2);
    let bytes = v["bytes"].as_u64().expect("bytes");
    assert_eq!(bytes, std::fs::metadata(&out).expect("package").len());
    assert!(v["bytes_per_10s"].as_f64().expect("rate") > bytes as f64);
    // ETC2 RGB at 4 bits per texel: the block data is an eighth of RGBA8,
    // and zlib takes the unread blocks out of the stored layers.
    let layers = v["bytes_by_kind"]
        .as_array()
        .expect("kinds")
        .iter()
        .find(|k| k[0] == "layers")
        .and_then(|k| k[1].as_u64())
        .expect("layer bytes");
    let raw = v["uncompressed_layer_bytes"].as_u64().expect("raw");
    let blocks = v["block_layer_bytes"].as_u64().expect("block bytes");
    assert_eq!(blocks * 8, raw);
    assert!(layers < blocks, "{layers} stored of {blocks}");
    let skipped: Vec<&str> = v["skipped"]
        .as_array()
        .expect("skipped")
        .iter()
        .filter_map(|s| s["kind"].as_str())
        .collect();
    assert!(skipped.contains(&"unread texel blocks"), "{skipped:?}");
    assert!(skipped.contains(&"layer mips"), "{skipped:?}");
    fvv_package::Package::open(&out)
        .expect("opens")
        .verify()
        .expect("verifies");
    // Both modes in one package: the geometry once, both modes' chunks.
    let both = tmp.path().join("both.fvvpkg");
    let (ok, stdout, err) = fvv(&[
        "export",
        scene.to_str().expect("utf8"),
        "--out",
        both.to_str().expect("utf8"),
        "--mode",
        "both",
        "--uv-size",
        "128",
        "--layers",
        "2",
        "--json",
    ]);
    assert!(ok, "export both failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    let mut pkg = fvv_package::Package::open(&both).expect("opens");
    pkg.verify().expect("verifies");
    let m = pkg.manifest().clone();
    assert!(m.modes.layered && m.modes.relit && m.layers == 2 && !m.materials.is_empty());
    let count = |k: fvv_package::ChunkKind| m.chunks.iter().filter(|c| c.kind == k).count();
    assert_eq!(count(fvv_package::ChunkKind::PredictedPositions), 3);
    assert_eq!(count(fvv_package::ChunkKind::VertexSources), 1);
    assert_eq!(count(fvv_package::ChunkKind::LayerTexture), 6);
    assert_eq!(count(fvv_package::ChunkKind::MaterialMap), 3);
    assert_eq!(
        v["bytes"].as_u64(),
        Some(std::fs::metadata(&both).expect("file").len())
    );
    // No scratch parts left beside it.
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .expect("dir")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");

    // The relit package, and the player drawing it headless.
    let relit = tmp.path().join("relit.fvvpkg");
    let (ok, stdout, err) = fvv(&[
        "export",
        scene.to_str().expect("utf8"),
        "--out",
        relit.to_str().expect("utf8"),
        "--mode",
        "relit",
        "--uv-size",
        "128",
        "--json",
    ]);
    assert!(ok, "relit export failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    let kinds: Vec<&str> = v["bytes_by_kind"]
        .as_array()
        .expect("kinds")
        .iter()
        .filter_map(|k| k[0].as_str())
        .collect();
    assert!(
        kinds.contains(&"material maps") && kinds.contains(&"detail maps"),
        "{kinds:?}"
    );
    let clipped = v["detail_clipped_share"].as_f64().expect("clipped");
    assert!((0.0..0.05).contains(&clipped), "{clipped}");
    let m = fvv_package::Package::open(&relit)
        .expect("opens")
        .manifest()
        .clone();
    assert!(m.modes.relit && !m.materials.is_empty() && m.detail_range > 0.0);
    let (ok, stdout, err) = fvv(&[
        "play",
        relit.to_str().expect("utf8"),
        "--headless",
        "--json",
    ]);
    assert!(ok, "relit play failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    assert_eq!(v["upload"], "relit");
    assert_eq!(v["frames_rendered"], 3);
}

#[test]
fn eval_and_play_a_package() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scene = tmp.path().join("scene");
    sample(&scene, &[]);
    let out = tmp.path().join("take.fvvpkg");
    let s = scene.to_str().expect("utf8");
    let p = out.to_str().expect("utf8");
    let (ok, _, err) = fvv(&["export", s, "--out", p, "--uv-size", "128", "--layers", "3"]);
    assert!(ok, "export failed: {err}");

    // The package scored against the uncompressed layers on its frames.
    let (ok, stdout, err) = fvv(&["eval", s, "--package", p, "--json"]);
    assert!(ok, "eval --package failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    let pkg = &v["package"];
    assert_eq!(
        pkg["bytes"].as_u64(),
        Some(std::fs::metadata(&out).expect("file").len())
    );
    assert!(pkg["bytes_per_10s"].as_f64().expect("rate") > 0.0);
    assert_eq!(pkg["layers"], 3);
    assert_eq!(v["uv_size"], 128);
    assert_eq!(v["frames"].as_array().map(Vec::len), Some(3));
    let loss = pkg["psnr_loss_db"].as_f64().expect("loss");
    let heldout = v["heldout"]["psnr_avg"].as_f64().expect("package psnr");
    let base = pkg["uncompressed"]["heldout"]["psnr_avg"]
        .as_f64()
        .expect("uncompressed psnr");
    assert!(
        (base - heldout - loss).abs() < 1e-9,
        "{base} - {heldout} != {loss}"
    );
    // Compression costs something, and not much at ASTC 8x8.
    assert!(loss > -0.5 && loss < 3.0, "loss {loss} dB");

    // Headless playback of a held-out camera of the scene: one PNG a frame.
    let pngs = tmp.path().join("pngs");
    let (ok, stdout, err) = fvv(&[
        "play",
        p,
        "--headless",
        "--scene",
        s,
        "--camera",
        "nov_01",
        "--frames",
        "1..3",
        "--out",
        pngs.to_str().expect("utf8"),
        "--json",
    ]);
    assert!(ok, "play failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    assert_eq!(v["frames_rendered"], 2);
    assert_eq!(v["pngs"], 2);
    for key in ["render_ms", "load_ms", "upload_ms", "wait_ms"] {
        assert!(v[key]["p50"].as_f64().is_some(), "{key}");
    }
    for f in [1, 2] {
        let img = image::open(pngs.join(format!("nov_01_{f:04}.png")))
            .expect("png")
            .to_rgba8();
        assert_eq!(img.dimensions(), (160, 160));
        let covered = img.pixels().filter(|p| p[3] > 0).count();
        assert!(
            covered > 1000,
            "frame {f}: the figure is drawn ({covered} px)"
        );
    }
    // A camera that is nowhere is named as such.
    let (ok, _, err) = fvv(&["play", p, "--headless", "--camera", "nobody"]);
    assert!(!ok && err.contains("no camera nobody"), "{err}");
}
