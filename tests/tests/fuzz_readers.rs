//! Mutation fuzzing on stable of the scene reader (scene.json and the OBJ
//! meshes), the label PNG reader and the project reader: thousands of
//! damaged copies of valid files, each read as the studio and the command
//! line read them. A reader must never panic and never allocate what the
//! file merely claims: it refuses the file with an error, or returns
//! something whose invariants hold. The seeds are fixed, so a failure
//! names a case that reproduces. `core/fuzz/` runs the same checks under
//! libFuzzer for longer runs.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::sync::Arc;

use fvv_core::labels::{LabelMap, MAX_LABEL_SIDE, decode_label_png, write_label_png};
use fvv_core::project::{self, MaterialEntry, ProjectData, Settings, Slot, ViewState};
use fvv_core::rng::Rng;
use fvv_core::scene::Scene;
use fvv_tests::fuzz;

/// Runs `check` on `input`, turning a panic into a failure that names the
/// case.
fn no_panic(what: &str, case: usize, check: impl FnOnce() -> Result<(), String>) {
    match catch_unwind(AssertUnwindSafe(check)) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => panic!("{what} case {case}: {e}"),
        Err(_) => panic!("{what} case {case} panicked"),
    }
}

fn scene_ok(dir: &Path) -> Result<bool, String> {
    let Ok(scene) = Scene::open(dir) else {
        return Ok(false);
    };
    let t = &scene.topology;
    if t.tris
        .iter()
        .flatten()
        .any(|&i| i as usize >= t.vertex_count)
        || t.tri_uvs
            .iter()
            .flatten()
            .any(|&i| i as usize >= t.uvs.len())
        || t.tris.len() != t.tri_uvs.len()
    {
        return Err("topology indices out of range".into());
    }
    if scene.cameras.is_empty() || scene.capture.is_empty() {
        return Err("a scene without cameras opened".into());
    }
    for c in &scene.cameras {
        if c.width == 0 || c.height == 0 {
            return Err(format!("camera {} is empty", c.name));
        }
    }
    // Later frames are read against frame 0's topology.
    for f in 0..scene.frames().min(2) {
        if let Ok(p) = scene.load_positions(f)
            && (p.len() != t.vertex_count || p.iter().any(|v| !v.is_finite()))
        {
            return Err(format!("frame {f}: bad positions"));
        }
    }
    Ok(true)
}

#[test]
fn mutated_scenes_never_panic() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let good = tmp.path().join("good");
    fvv_tests::small_sample(&good, 2, true);
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(good.join("scene.json")).expect("scene.json"))
            .expect("valid JSON");
    let obj0 = std::fs::read_to_string(good.join("meshes/frame_0000.obj")).expect("mesh");
    let obj1 = std::fs::read_to_string(good.join("meshes/frame_0001.obj")).expect("mesh");
    assert!(scene_ok(&good).expect("valid"), "the seed scene opens");
    let dir = tmp.path().join("case");
    std::fs::create_dir_all(dir.join("meshes")).expect("folder");
    let mut rng = Rng::new(21);
    let (mut opened, cases) = (0, 1500);
    for case in 0..cases {
        let (mut j, mut m0, mut m1) = (
            serde_json::to_vec_pretty(&json).expect("serialises"),
            obj0.clone(),
            obj1.clone(),
        );
        match rng.below(5) {
            0 => j = fuzz::json(&mut rng, &json),
            1 => j = fuzz::bytes(&mut rng, &j),
            2 => m0 = fuzz::obj(&mut rng, &obj0),
            3 => m1 = fuzz::obj(&mut rng, &obj1),
            _ => m0 = String::from_utf8_lossy(&fuzz::bytes(&mut rng, obj0.as_bytes())).into(),
        }
        std::fs::write(dir.join("scene.json"), &j).expect("write");
        std::fs::write(dir.join("meshes/frame_0000.obj"), &m0).expect("write");
        std::fs::write(dir.join("meshes/frame_0001.obj"), &m1).expect("write");
        no_panic("scene", case, || {
            opened += usize::from(scene_ok(&dir)?);
            Ok(())
        });
    }
    eprintln!("scene reader: {cases} executions, {opened} opened");
    // Most edits are refused, some (a changed value the format allows) open.
    assert!(opened > 0 && opened < cases, "{opened} of {cases} opened");
}

fn label_seeds() -> Vec<Vec<u8>> {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut seeds = Vec::new();
    // Indexed at 1, 2, 4 and 8 bits (the writer picks the depth by the
    // largest id), and greyscale.
    for (i, max) in [1u8, 3, 15, 200].into_iter().enumerate() {
        let mut m = LabelMap::new(37, 23);
        for (k, id) in m.ids.iter_mut().enumerate() {
            *id = (k % (usize::from(max) + 1)) as u8;
        }
        let p = tmp.path().join(format!("{i}.png"));
        write_label_png(&p, &m).expect("write");
        seeds.push(std::fs::read(&p).expect("read"));
    }
    let mut grey = Vec::new();
    image::GrayImage::from_fn(19, 11, |x, y| image::Luma([(x * y % 7) as u8]))
        .write_to(&mut Cursor::new(&mut grey), image::ImageFormat::Png)
        .expect("grey PNG");
    seeds.push(grey);
    seeds
}

fn label_ok(bytes: &[u8]) -> Result<bool, String> {
    match decode_label_png(Cursor::new(bytes), "case") {
        Ok(m) => {
            if m.ids.len() != m.width as usize * m.height as usize {
                return Err(format!(
                    "{}×{} map with {} ids",
                    m.width,
                    m.height,
                    m.ids.len()
                ));
            }
            Ok(true)
        }
        Err(_) => Ok(false),
    }
}

#[test]
fn mutated_label_pngs_never_panic() {
    let seeds = label_seeds();
    for s in &seeds {
        assert_eq!(label_ok(s), Ok(true), "the seeds decode");
    }
    let mut rng = Rng::new(22);
    let (mut decoded, cases) = (0, 4000);
    for case in 0..cases {
        let seed = &seeds[rng.below(seeds.len())];
        let b = if rng.below(3) == 0 {
            fuzz::bytes(&mut rng, seed)
        } else {
            fuzz::png(&mut rng, seed)
        };
        no_panic("label png", case, || {
            decoded += usize::from(label_ok(&b)?);
            Ok(())
        });
    }
    eprintln!("label PNG reader: {cases} executions, {decoded} decoded");
    assert!(
        decoded > 0 && decoded < cases,
        "{decoded} of {cases} decoded"
    );
}

#[test]
fn label_png_claiming_an_absurd_size_is_refused_before_allocating() {
    let seed = &label_seeds()[3];
    for (w, h) in [
        (u32::MAX >> 1, 1u32),
        (MAX_LABEL_SIDE + 1, 1),
        (1 << 20, 1 << 20),
    ] {
        let mut b = seed.clone();
        // IHDR is the first chunk: length at 8, type at 12, data at 16.
        b[16..20].copy_from_slice(&w.to_be_bytes());
        b[20..24].copy_from_slice(&h.to_be_bytes());
        fuzz::seal_png_chunk(&mut b, 8, 13);
        let e = decode_label_png(Cursor::new(&b), "big").expect_err("refused");
        assert!(
            e.to_string().contains("larger than") || e.to_string().contains("not a readable"),
            "{w}×{h}: {e}"
        );
    }
}

fn project_seed() -> ProjectData {
    let labels = (0..3)
        .map(|f| {
            let mut m = LabelMap::new(32, 32);
            for (k, id) in m.ids.iter_mut().enumerate() {
                *id = ((k + f) % 3) as u8;
            }
            (f, (Arc::new(m), f == 0))
        })
        .collect::<BTreeMap<_, _>>();
    ProjectData {
        relight: Default::default(),
        scene: "../scene".into(),
        uv_size: 32,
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
        confidence: BTreeMap::from([(1, 0.5), (2, 0.75)]),
        settings: Settings::default(),
        view: ViewState::default(),
    }
}

fn project_ok(dir: &Path) -> Result<bool, String> {
    let Ok((data, _damaged)) = project::load_salvaging(dir, Slot::Main) else {
        return Ok(false);
    };
    let ids: Vec<u8> = data.materials.iter().map(|m| m.id).collect();
    for (f, (m, _)) in &data.labels {
        if m.width != data.uv_size || m.height != data.uv_size {
            return Err(format!(
                "frame {f}: a {}×{} map in a {} project",
                m.width, m.height, data.uv_size
            ));
        }
        if m.ids.iter().any(|&i| i != 0 && !ids.contains(&i)) {
            return Err(format!("frame {f}: an id that is no material"));
        }
    }
    if data.confidence.values().any(|c| !c.is_finite()) {
        return Err("a non-finite confidence loaded".into());
    }
    Ok(true)
}

#[test]
fn mutated_projects_never_panic() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let good = tmp.path().join("good");
    project::save(&good, &project_seed(), Slot::Main).expect("save");
    assert_eq!(project_ok(&good), Ok(true), "the seed project loads");
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(good.join("project.json")).expect("project.json"))
            .expect("valid JSON");
    let labels: Vec<_> = std::fs::read_dir(good.join("labels"))
        .expect("labels")
        .map(|e| e.expect("entry").path())
        .collect();
    assert!(!labels.is_empty());
    let mut rng = Rng::new(23);
    let (mut loaded, cases) = (0, 1500);
    for case in 0..cases {
        let dir = tmp.path().join(format!("case{}", case % 4));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(dir.join("labels")).expect("folder");
        for l in &labels {
            std::fs::copy(l, dir.join("labels").join(l.file_name().expect("name"))).expect("copy");
        }
        let mut j = serde_json::to_vec_pretty(&json).expect("serialises");
        match rng.below(3) {
            0 => j = fuzz::json(&mut rng, &json),
            1 => j = fuzz::bytes(&mut rng, &j),
            _ => {
                let l = &labels[rng.below(labels.len())];
                let b = fuzz::png(&mut rng, &std::fs::read(l).expect("read"));
                std::fs::write(dir.join("labels").join(l.file_name().expect("name")), b)
                    .expect("write");
            }
        }
        std::fs::write(dir.join("project.json"), &j).expect("write");
        no_panic("project", case, || {
            loaded += usize::from(project_ok(&dir)?);
            Ok(())
        });
    }
    eprintln!("project reader: {cases} executions, {loaded} loaded");
    assert!(loaded > 0 && loaded < cases, "{loaded} of {cases} loaded");
}
