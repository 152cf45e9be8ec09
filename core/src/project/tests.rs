//! Tests of projects: round trips, atomic and incremental saves, recovery, damaged frames.

use super::save::label_name;
use super::*;
use crate::labels::write_label_png;
use proptest::prelude::*;

fn material(id: u8, name: &str) -> MaterialEntry {
    MaterialEntry {
        id,
        name: name.into(),
        colour: crate::labels::palette_colour(id),
        visible: id % 2 == 1,
        locked: id == 2,
    }
}

fn map(size: u32, seed: u8, ids: &[u8]) -> LabelMap {
    let mut m = LabelMap::new(size, size);
    for (i, v) in m.ids.iter_mut().enumerate() {
        *v = ids[(i * 7 + seed as usize) % ids.len()];
    }
    m
}

/// The label files a slot's JSON references, as `files` lists them.
fn referenced_files(dir: &Path, slot: Slot) -> BTreeSet<String> {
    let text = std::fs::read_to_string(dir.join(slot.json())).expect("read");
    let f: ProjectFile = serde_json::from_str(&text).expect("schema");
    f.frames.into_iter().map(|e| e.labels).collect()
}

fn data(seed: u8) -> ProjectData {
    let mut labels = BTreeMap::new();
    labels.insert(0, (Arc::new(map(6, seed, &[0, 1, 2])), true));
    labels.insert(3, (Arc::new(map(6, seed + 1, &[1, 5])), false));
    labels.insert(12345, (Arc::new(map(6, seed + 2, &[0])), true));
    ProjectData {
        relight: Default::default(),
        scene: "../scene".into(),
        uv_size: 6,
        materials: vec![
            material(5, "skin"),
            material(1, "cloth"),
            material(2, "hair"),
        ],
        labels,
        confidence: BTreeMap::new(),
        settings: Settings {
            brush_radius: 3.5 + f32::from(seed),
            ..Settings::default()
        },
        view: ViewState {
            frame: 3,
            zoom: 1.25,
            pan: [-3.0, 7.5],
            orbit_yaw: 0.3,
            orbit_pitch: -0.2,
            orbit_distance: 2.5,
        },
    }
}

fn files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for sub in ["", "labels", "recovery"] {
        if let Ok(rd) = std::fs::read_dir(dir.join(sub)) {
            for e in rd.flatten() {
                if e.path().is_file() {
                    let n = e.file_name().to_string_lossy().into_owned();
                    out.push(if sub.is_empty() {
                        n
                    } else {
                        format!("{sub}/{n}")
                    });
                }
            }
        }
    }
    out.sort();
    out
}

#[test]
fn save_and_load_round_trip_and_layout() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("proj");
    let d = data(0);
    save(&dir, &d, Slot::Main).expect("save");
    assert_eq!(load(&dir, Slot::Main).expect("load"), d);
    assert_eq!(
        files(&dir),
        [
            "labels/frame_0000.g1.png",
            "labels/frame_0003.g1.png",
            "labels/frame_12345.g1.png",
            "project.json"
        ]
    );
    // The next save is generation 2: it writes the maps that changed
    // under its own names, keeps the file of the one that did not
    // (frame 12345), removes the rest of generation 1's files, and
    // keeps files that are not its own.
    std::fs::write(dir.join("labels/notes.txt"), "mine").expect("write");
    let mut d2 = data(1);
    d2.labels.remove(&3);
    save(&dir, &d2, Slot::Main).expect("save");
    assert_eq!(load(&dir, Slot::Main).expect("load"), d2);
    assert_eq!(
        files(&dir),
        [
            "labels/frame_0000.g2.png",
            "labels/frame_12345.g1.png",
            "labels/notes.txt",
            "project.json"
        ]
    );
    let text = std::fs::read_to_string(dir.join("project.json")).expect("read");
    let f: ProjectFile = serde_json::from_str(&text).expect("schema");
    assert_eq!(
        (f.format.as_str(), f.version, f.generation),
        (FORMAT, VERSION, 2)
    );
    assert_eq!(f.frames[1].labels, "labels/frame_12345.g1.png");
    assert_eq!(f.frames[1].digest, Some(label_digest(&d2.labels[&12345].0)));
}

#[test]
fn a_damaged_label_map_leaves_the_rest_loadable() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    let d = data(0);
    save(dir, &d, Slot::Main).expect("save");
    std::fs::write(dir.join("labels/frame_0003.g1.png"), b"not a png").expect("corrupt");
    let e = load(dir, Slot::Main).expect_err("strict load refuses");
    assert!(e.to_string().contains("frame_0003.g1.png"), "{e}");
    let (got, damaged) = load_salvaging(dir, Slot::Main).expect("the rest loads");
    assert_eq!(damaged.len(), 1);
    assert_eq!((damaged[0].frame, damaged[0].keyframe), (3, false));
    assert!(damaged[0].error.to_string().contains("frame_0003.g1.png"));
    let mut want = d.clone();
    want.labels.remove(&3);
    want.confidence.remove(&3);
    assert_eq!(got, want);
    // The damaged file is kept apart, and survives the next save.
    let kept = keep_damaged(dir, Slot::Main, &damaged[0]).expect("kept");
    save(dir, &got, Slot::Main).expect("save");
    assert_eq!(std::fs::read(&kept).expect("copy"), b"not a png");
    assert_eq!(load(dir, Slot::Main).expect("clean now"), want);
    // A wrong-sized map is damage of the frame, not of the project.
    write_label_png(&dir.join("labels/frame_0000.g1.png"), &LabelMap::new(2, 2)).expect("write");
    let (_, damaged) = load_salvaging(dir, Slot::Main).expect("loads");
    assert_eq!(damaged.iter().map(|d| d.frame).collect::<Vec<_>>(), vec![0]);
}

#[test]
fn a_save_writes_only_the_maps_that_changed() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    let mut d = data(0);
    save(dir, &d, Slot::Main).expect("save");
    let before = files(dir);
    // Change one texel of frame 3 only.
    let three = Arc::make_mut(&mut d.labels.get_mut(&3).expect("frame 3").0);
    three.ids[0] = if three.ids[0] == 1 { 5 } else { 1 };
    save(dir, &d, Slot::Main).expect("save");
    let after = files(dir);
    assert_eq!(load(dir, Slot::Main).expect("load"), d);
    assert!(after.contains(&"labels/frame_0003.g2.png".to_string()));
    for kept in ["labels/frame_0000.g1.png", "labels/frame_12345.g1.png"] {
        assert!(before.contains(&kept.to_string()) && after.contains(&kept.to_string()));
    }
    assert!(!after.contains(&"labels/frame_0003.g1.png".to_string()));
    // An unchanged map whose file went missing is written again.
    std::fs::remove_file(dir.join("labels/frame_0000.g1.png")).expect("rm");
    save(dir, &d, Slot::Main).expect("save");
    assert!(files(dir).contains(&"labels/frame_0000.g3.png".to_string()));
    assert_eq!(load(dir, Slot::Main).expect("load"), d);
    // Digests tell maps apart by size and by any texel.
    let m = LabelMap::new(4, 2);
    let mut m2 = m.clone();
    m2.ids[7] = 1;
    assert_ne!(label_digest(&m), label_digest(&m2));
    assert_ne!(label_digest(&m), label_digest(&LabelMap::new(2, 4)));
    assert_eq!(label_digest(&m), label_digest(&m.clone()));
}

#[test]
fn recovery_slot_is_separate_and_main_save_supersedes_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    assert_eq!(recovery_available(dir), None);
    let (a, b, c) = (data(0), data(1), data(2));
    save(dir, &a, Slot::Main).expect("main");
    let main_bytes = std::fs::read(dir.join("project.json")).expect("read");
    assert_eq!(recovery_available(dir), None);
    save(dir, &b, Slot::Recovery).expect("recovery");
    save(dir, &b, Slot::Recovery).expect("recovery again");
    // The autosave never touches the main save.
    assert_eq!(
        std::fs::read(dir.join("project.json")).expect("read"),
        main_bytes
    );
    assert_eq!(load(dir, Slot::Main).expect("main"), a);
    assert_eq!(load(dir, Slot::Recovery).expect("recovery"), b);
    let stamp = |name: &str| read_header(&dir.join(name)).and_then(|h| h.saved_at);
    let rec = recovery_available(dir).expect("newer recovery");
    assert_eq!(Some(rec), stamp("recovery.json"));
    assert!(rec > stamp("project.json").expect("stamp"));
    // The second autosave of the same maps wrote nothing new.
    assert!(files(dir).contains(&"recovery/frame_0003.g1.png".to_string()));
    assert!(!files(dir).contains(&"recovery/frame_0003.g2.png".to_string()));
    // A main save removes the autosave.
    save(dir, &c, Slot::Main).expect("main");
    assert_eq!(recovery_available(dir), None);
    assert!(!dir.join("recovery.json").exists() && !dir.join("recovery").exists());
    // A recovery without any main save is offered; discarding removes it.
    std::fs::remove_file(dir.join("project.json")).expect("rm");
    save(dir, &b, Slot::Recovery).expect("recovery");
    assert!(recovery_available(dir).is_some());
    discard_recovery(dir).expect("discard");
    assert_eq!(recovery_available(dir), None);
    assert!(!dir.join("recovery").exists());
    discard_recovery(dir).expect("nothing to discard");
    // A recovery older than the main save (a main save killed before its
    // clean-up) is not offered.
    save(dir, &b, Slot::Recovery).expect("recovery");
    let mut old = std::fs::read_to_string(dir.join("recovery.json")).expect("read");
    let r = stamp("recovery.json").expect("stamp");
    old = old.replace(
        &format!("\"saved_at_unix_ms\": {r}"),
        "\"saved_at_unix_ms\": 5",
    );
    std::fs::write(dir.join("recovery.json"), old).expect("write");
    std::fs::write(
        dir.join("project.json"),
        serde_json::json!({"format": FORMAT, "version": 1, "saved_at_unix_ms": 6}).to_string(),
    )
    .expect("write");
    assert_eq!(recovery_available(dir), None);
}

/// A kill at any point of a save leaves the old or the new project, never
/// a broken one, and the slot not saved to is untouched.
#[test]
fn interrupted_save_leaves_old_or_new_project() {
    let (a, b, r) = (data(0), data(1), data(2));
    for slot in [Slot::Main, Slot::Recovery] {
        let mut completed = false;
        let mut saw_new = false;
        for k in 0..100 {
            let tmp = tempfile::tempdir().expect("tempdir");
            let dir = tmp.path();
            save(dir, &a, Slot::Main).expect("main");
            save(dir, &r, Slot::Recovery).expect("recovery");
            let old = if slot == Slot::Main { &a } else { &r };
            let done = save_steps(dir, &b, slot, Some(k)).expect("partial save");
            let now = load(dir, slot).expect("loadable after a kill");
            assert!(now == *old || now == b, "step {k}: neither old nor new");
            saw_new |= now == b;
            if slot == Slot::Main {
                // Once the new main save is committed, the older
                // autosave is never offered, even before its removal.
                let offered = recovery_available(dir);
                if now == b {
                    assert_eq!(offered, None, "step {k}");
                } else {
                    assert!(offered.is_some(), "step {k}");
                    assert_eq!(load(dir, Slot::Recovery).expect("recovery"), r);
                }
            } else {
                assert_eq!(load(dir, Slot::Main).expect("main untouched"), a);
            }
            // The next full save cleans up whatever the kill left.
            save(dir, &b, slot).expect("resave");
            assert_eq!(load(dir, slot).expect("load"), b);
            let referenced = referenced_files(dir, slot);
            let leftovers: Vec<String> = files(dir)
                .into_iter()
                .filter(|f| {
                    f.ends_with(".tmp")
                        || (f.starts_with(&format!("{}/", slot.folder()))
                            && !referenced.contains(f))
                })
                .collect();
            assert!(leftovers.is_empty(), "step {k}: {leftovers:?}");
            if done {
                completed = true;
                assert!(k > 5, "the save has several steps");
                break;
            }
        }
        assert!(completed && saw_new, "{slot:?}");
    }
}

#[test]
fn newer_version_other_format_and_garbage_are_refused_clearly() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    save(dir, &data(0), Slot::Main).expect("save");
    let good = std::fs::read_to_string(dir.join("project.json")).expect("read");
    // A newer version may have another schema: still NewerVersion.
    std::fs::write(
        dir.join("project.json"),
        r#"{"format":"fvv-project","version":7,"something":"new"}"#,
    )
    .expect("write");
    let e = load(dir, Slot::Main).expect_err("newer");
    assert!(
        matches!(
            e,
            ProjectError::NewerVersion {
                version: 7,
                supported: VERSION,
                ..
            }
        ),
        "{e:?}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains("version 7") && msg.contains(&format!("up to {VERSION}")),
        "{msg}"
    );
    // Saving over it is refused rather than destroying it.
    assert!(matches!(
        save(dir, &data(0), Slot::Main),
        Err(ProjectError::NewerVersion { version: 7, .. })
    ));
    std::fs::write(
        dir.join("project.json"),
        r#"{"format":"fvv-layers","version":1}"#,
    )
    .expect("write");
    let e = load(dir, Slot::Main).expect_err("other format");
    assert!(
        matches!(&e, ProjectError::NotAProject { found_format, .. } if found_format == "\"fvv-layers\""),
        "{e:?}"
    );
    std::fs::write(dir.join("project.json"), "{\"format\": \"fvv-pro").expect("write");
    let e = load(dir, Slot::Main).expect_err("garbage");
    assert!(matches!(e, ProjectError::Json { .. }), "{e:?}");
    assert!(e.to_string().contains("project.json"), "{e}");
    std::fs::write(
        dir.join("project.json"),
        good.replace("\"uv_size\"", "\"uv\""),
    )
    .expect("write");
    let e = load(dir, Slot::Main).expect_err("schema");
    assert!(
        matches!(e, ProjectError::Json { .. }) && e.to_string().contains("uv_size"),
        "{e}"
    );
    let e = load(dir, Slot::Recovery).expect_err("no recovery");
    assert!(
        matches!(e, ProjectError::Io { .. }) && e.to_string().contains("recovery.json"),
        "{e}"
    );
}

#[test]
fn inconsistent_projects_are_invalid_with_the_file_named() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    save(dir, &data(0), Slot::Main).expect("save");
    let good = std::fs::read_to_string(dir.join("project.json")).expect("read");
    let expect_invalid = |text: &str, needle: &str| {
        std::fs::write(dir.join("project.json"), text).expect("write");
        let e = load(dir, Slot::Main).expect_err(needle);
        assert!(matches!(e, ProjectError::Invalid { .. }), "{e:?}");
        assert!(e.to_string().contains(needle), "{e} lacks {needle}");
    };
    std::fs::remove_file(dir.join("labels/frame_0003.g1.png")).expect("rm");
    expect_invalid(&good, "frame_0003.g1.png");
    save(dir, &data(0), Slot::Main).expect("save");
    let good = std::fs::read_to_string(dir.join("project.json")).expect("read");
    expect_invalid(
        &good.replace("\"id\": 1,", "\"id\": 5,"),
        "id 5 is used twice",
    );
    expect_invalid(&good.replace("\"id\": 1,", "\"id\": 0,"), "id 0");
    // Frame 0's map uses id 1: without material 1 it is invalid.
    expect_invalid(&good.replace("\"id\": 1,", "\"id\": 9,"), "uses id 1");
    // Unchanged maps kept their generation-1 files; frame 3's, deleted
    // above, was written again.
    expect_invalid(
        &good.replace("\"uv_size\": 6", "\"uv_size\": 8"),
        "frame_0000.g1.png",
    );
    expect_invalid(
        &good.replace("labels/frame_0003.g2.png", "../elsewhere.png"),
        "inside the project",
    );
    // A size no atlas has, refused before a map that size is made.
    expect_invalid(
        &good.replace("\"uv_size\": 6", "\"uv_size\": 4000000000"),
        "not between 1 and 16384",
    );
    std::fs::write(dir.join("project.json"), &good).expect("write");
    assert_eq!(load(dir, Slot::Main).expect("good again"), data(0));

    // Saving refuses what loading would refuse.
    let mut bad = data(0);
    bad.materials.push(material(1, "again"));
    assert!(matches!(
        save(dir, &bad, Slot::Main),
        Err(ProjectError::Invalid { .. })
    ));
    let mut bad = data(0);
    bad.labels.insert(9, (Arc::new(LabelMap::new(5, 6)), false));
    assert!(matches!(
        save(dir, &bad, Slot::Main),
        Err(ProjectError::Invalid { .. })
    ));
    let mut bad = data(0);
    bad.settings.overlay_opacity = f32::NAN;
    assert!(matches!(
        save(dir, &bad, Slot::Recovery),
        Err(ProjectError::Invalid { .. })
    ));
    assert_eq!(load(dir, Slot::Main).expect("untouched"), data(0));
    assert!(!dir.join("recovery.json").exists());
}

#[test]
fn documented_example_follows_the_schema() {
    let src = include_str!("mod.rs");
    let doc: String = src
        .lines()
        .filter_map(|l| l.strip_prefix("//!"))
        .map(|l| l.strip_prefix(' ').unwrap_or(l))
        .collect::<Vec<_>>()
        .join("\n");
    let start = doc.find("```json").expect("example") + "```json".len();
    let len = doc[start..].find("```").expect("end of example");
    let path = Path::new("project.json");
    let f = parse(path, &doc.as_bytes()[start..start + len]).expect("example parses");
    check_header(path, &f).expect("example is valid");
    assert_eq!((f.uv_size, f.generation, f.frames.len()), (2048, 7, 1));
    assert_eq!(f.frames[0].labels, format!("labels/{}", label_name(0, 7)));
}

#[test]
fn older_files_without_settings_or_view_load_with_defaults() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    std::fs::write(
        dir.join("project.json"),
        r#"{"format":"fvv-project","version":1,"scene":"s","uv_size":4,"generation":0,
            "materials":[],"frames":[],"settings":{"brush_radius":3.0},"saved_at_unix_ms":1}"#,
    )
    .expect("write");
    let d = load(dir, Slot::Main).expect("load");
    assert_eq!(
        d.settings,
        Settings {
            brush_radius: 3.0,
            ..Settings::default()
        }
    );
    assert_eq!(d.view, ViewState::default());
    assert_eq!(d.relight, RelightSettings::for_uv_size(4));
    assert!(d.labels.is_empty());
}

#[test]
fn relight_settings_round_trip_and_version_1_files_still_load() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    let mut d = data(3);
    d.relight.sigma = 13.5;
    d.relight.materials.insert(
        5,
        MaterialParams {
            kd: glam::Vec3::new(0.5, 0.25, 0.125),
            is: 0.07,
            rho: 0.0,
        },
    );
    d.relight.lighting.lights[0].strength = 1.5;
    save(dir, &d, Slot::Main).expect("save");
    let text = std::fs::read_to_string(dir.join("project.json")).expect("json");
    assert!(text.contains("\"version\": 2"), "{text}");
    assert_eq!(load(dir, Slot::Main).expect("load"), d);
    // The same project written by a version-1 build: no `relight` field.
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("json");
    v["version"] = 1.into();
    v.as_object_mut().expect("object").remove("relight");
    std::fs::write(dir.join("project.json"), v.to_string()).expect("write");
    let old = load(dir, Slot::Main).expect("version 1 loads");
    assert_eq!(old.relight, RelightSettings::for_uv_size(d.uv_size));
    assert_ne!(
        old.relight.sigma,
        RelightSettings::default().sigma,
        "the cutoff follows the grid"
    );
    assert_eq!((old.labels, old.materials), (d.labels, d.materials));
}

#[test]
fn a_non_finite_relight_number_is_refused_before_anything_is_written() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    let mut d = data(1);
    d.relight.materials.insert(
        2,
        MaterialParams {
            is: f32::NAN,
            ..MaterialParams::default()
        },
    );
    let Err(ProjectError::Invalid { message, .. }) = save(dir, &d, Slot::Main) else {
        panic!("a NaN i_s was saved");
    };
    assert!(message.contains("relight.materials.2.is"), "{message}");
    assert!(!dir.join("project.json").exists());
    d.relight.materials.clear();
    d.relight.lighting.lights[0].direction.y = f32::INFINITY;
    let Err(ProjectError::Invalid { message, .. }) = save(dir, &d, Slot::Main) else {
        panic!("an infinite light direction was saved");
    };
    assert!(
        message.contains("relight.lighting.lights[0].direction[1]"),
        "{message}"
    );
}

#[test]
fn confidence_is_optional_per_frame_and_checked() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    let mut d = data(0);
    d.confidence.insert(3, 0.75);
    save(dir, &d, Slot::Main).expect("save");
    assert_eq!(load(dir, Slot::Main).expect("load"), d);
    let text = std::fs::read_to_string(dir.join("project.json")).expect("read");
    let f: ProjectFile = serde_json::from_str(&text).expect("schema");
    let by_frame: Vec<(usize, Option<f32>)> =
        f.frames.iter().map(|e| (e.frame, e.confidence)).collect();
    assert_eq!(by_frame, [(0, None), (3, Some(0.75)), (12345, None)]);
    // Only the frame that has one writes the field.
    assert_eq!(text.matches("\"confidence\"").count(), 1);

    // A file written before confidences existed loads without them.
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("json");
    for e in v["frames"].as_array_mut().expect("frames") {
        e.as_object_mut().expect("entry").remove("confidence");
    }
    std::fs::write(dir.join("project.json"), v.to_string()).expect("write");
    let old = load(dir, Slot::Main).expect("old file loads");
    assert!(old.confidence.is_empty());
    assert_eq!(old.labels, d.labels);

    v["frames"][1]["confidence"] = 1.5.into();
    std::fs::write(dir.join("project.json"), v.to_string()).expect("write");
    let e = load(dir, Slot::Main).expect_err("out of range");
    assert!(e.to_string().contains("confidence of frame 3"), "{e}");

    // A confidence without its label map is not saved; a non-finite
    // one is refused.
    let mut stray = d.clone();
    stray.confidence.insert(7, f32::NAN);
    save(dir, &stray, Slot::Recovery).expect("save");
    assert_eq!(
        load(dir, Slot::Recovery).expect("load").confidence,
        d.confidence
    );
    let mut bad = d.clone();
    bad.confidence.insert(0, f32::NAN);
    assert!(matches!(
        save(dir, &bad, Slot::Recovery),
        Err(ProjectError::Invalid { .. })
    ));
}

#[test]
fn scene_paths_are_relative_and_resolve_back() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path();
    let scene = root.join("captures/take1");
    std::fs::create_dir_all(&scene).expect("mkdir");
    // The project folder need not exist yet.
    let proj = root.join("work/p.fvvproj");
    let rel = relative_scene_path(&proj, &scene);
    assert_eq!(rel, "../../captures/take1");
    std::fs::create_dir_all(&proj).expect("mkdir");
    let back = resolve_scene_path(&proj, &rel);
    assert_eq!(
        back.canonicalize().expect("exists"),
        scene.canonicalize().expect("exists")
    );
    assert_eq!(relative_scene_path(&scene, &scene.join("sub/../x")), "x");
    assert_eq!(relative_scene_path(&scene, &scene), ".");
    assert_eq!(resolve_scene_path(&scene, "."), scene);
    let abs = scene.to_string_lossy().into_owned();
    assert_eq!(resolve_scene_path(&proj, &abs), scene);
}

fn finite() -> impl Strategy<Value = f32> {
    prop_oneof![
        -1e6f32..1e6,
        any::<f32>().prop_filter("finite", |x| x.is_finite())
    ]
}

fn project() -> impl Strategy<Value = ProjectData> {
    let materials = prop::collection::btree_set(1u8..=255, 0..6).prop_flat_map(|ids| {
        let n = ids.len();
        (
            Just(ids.into_iter().collect::<Vec<u8>>()),
            prop::collection::vec(
                ("\\PC{0,12}", any::<[u8; 3]>(), any::<bool>(), any::<bool>()),
                n,
            ),
        )
            .prop_map(|(ids, rest)| {
                ids.into_iter()
                    .zip(rest)
                    .map(|(id, (name, colour, visible, locked))| MaterialEntry {
                        id,
                        name,
                        colour,
                        visible,
                        locked,
                    })
                    .collect::<Vec<_>>()
            })
            .prop_shuffle()
    });
    (
        materials,
        1u32..6,
        prop::collection::btree_map(0usize..20_000, (any::<u64>(), any::<bool>()), 0..4),
        prop::array::uniform5(finite()),
        (any::<usize>(), prop::array::uniform6(finite())),
        "[a-z./]{0,10}",
    )
        .prop_map(|(materials, uv, frames, s, (frame, v), scene)| {
            let mut palette = vec![0u8];
            palette.extend(materials.iter().map(|m| m.id));
            // Propagated frames carry a confidence; keyframes may not.
            let confidence = frames
                .iter()
                .filter(|(_, (_, key))| !key)
                .map(|(&f, (seed, _))| (f, (seed >> 40) as f32 / (1u64 << 24) as f32))
                .collect();
            let labels = frames
                .into_iter()
                .map(|(f, (seed, key))| {
                    let mut m = LabelMap::new(uv, uv);
                    let mut r = crate::rng::Rng::new(seed);
                    for v in &mut m.ids {
                        *v = palette[r.below(palette.len())];
                    }
                    (f, (Arc::new(m), key))
                })
                .collect();
            ProjectData {
                relight: Default::default(),
                scene,
                uv_size: uv,
                materials,
                labels,
                confidence,
                settings: Settings {
                    overlay_opacity: s[0],
                    brush_radius: s[1],
                    brush_hardness: s[2],
                    fill_tolerance: s[3],
                    snap_tolerance: s[4],
                },
                view: ViewState {
                    frame,
                    zoom: v[0],
                    pan: [v[1], v[2]],
                    orbit_yaw: v[3],
                    orbit_pitch: v[4],
                    orbit_distance: v[5],
                },
            }
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn saves_round_trip_exactly(first in project(), second in project(), slot in prop_oneof![Just(Slot::Main), Just(Slot::Recovery)]) {
        let tmp = tempfile::tempdir().expect("tempdir");
        save(tmp.path(), &first, slot).expect("save");
        prop_assert_eq!(&load(tmp.path(), slot).expect("load"), &first);
        // Overwriting with another project keeps exactly that one.
        save(tmp.path(), &second, slot).expect("save");
        prop_assert_eq!(&load(tmp.path(), slot).expect("load"), &second);
    }
}
