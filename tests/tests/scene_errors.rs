//! Malformed captures get an error naming the file and the problem, never
//! a panic; frames are read lazily.

use std::path::Path;

use fvv_core::scene::Scene;
use fvv_tests::small_sample;

fn edit_json(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = dir.join("scene.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).expect("read")).expect("json");
    f(&mut v);
    std::fs::write(&p, serde_json::to_string(&v).expect("json")).expect("write");
}

fn open_err(dir: &Path) -> String {
    Scene::open(dir).expect_err("must be rejected").to_string()
}

#[test]
fn header_and_camera_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    small_sample(dir.path(), 2, false);
    edit_json(dir.path(), |v| v["version"] = 2.into());
    let e = open_err(dir.path());
    assert!(e.contains("scene.json") && e.contains("version 2"), "{e}");

    edit_json(dir.path(), |v| {
        v["version"] = 1.into();
        v["cameras"][1]["camera_to_world"] =
            serde_json::json!([[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]);
    });
    let e = open_err(dir.path());
    assert!(e.contains("cap_01") && e.contains("not invertible"), "{e}");

    edit_json(dir.path(), |v| {
        v["cameras"][1]["camera_to_world"][0][3] = serde_json::json!(f64::MAX)
    });
    // JSON cannot hold NaN; a huge value that overflows f32 is non-finite.
    let e = open_err(dir.path());
    assert!(e.contains("cap_01"), "{e}");

    edit_json(dir.path(), |v| {
        v["cameras"][1]["camera_to_world"] =
            serde_json::json!([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3], [0, 0, 0, 1]]);
        v["capture_cameras"][0] = "nobody".into();
    });
    let e = open_err(dir.path());
    assert!(e.contains("nobody"), "{e}");

    edit_json(dir.path(), |v| {
        v["capture_cameras"][0] = "cap_00".into();
        v["mesh"] = "meshes/frame_{frame:04}.obj{oops}".into();
    });
    let e = open_err(dir.path());
    assert!(e.contains("oops"), "{e}");

    edit_json(dir.path(), |v| {
        v["mesh"] = "meshes/frame_{frame:04}.obj".into();
        v.as_object_mut().expect("object").remove("cameras");
    });
    let e = open_err(dir.path());
    assert!(e.contains("scene.json") && e.contains("cameras"), "{e}");
}

#[test]
fn frame_file_errors_name_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    small_sample(dir.path(), 2, false);
    let scene = Scene::open(dir.path()).expect("valid");

    // Image size disagrees with the camera.
    let img = dir.path().join("images/cap_03/frame_0001.png");
    image::RgbaImage::new(10, 12).save(&img).expect("save");
    let e = scene
        .load_image(scene.camera_index("cap_03").expect("camera"), 1)
        .expect_err("size")
        .to_string();
    assert!(
        e.contains("frame_0001.png") && e.contains("10x12") && e.contains("256x256"),
        "{e}"
    );

    // Missing image.
    std::fs::remove_file(&img).expect("remove");
    let e = scene
        .load_image(scene.camera_index("cap_03").expect("camera"), 1)
        .expect_err("missing")
        .to_string();
    assert!(e.contains("frame_0001.png"), "{e}");

    // A quad face, and an index out of range.
    let obj = dir.path().join("meshes/frame_0001.obj");
    let text = std::fs::read_to_string(&obj).expect("read");
    std::fs::write(&obj, format!("{text}f 1/1 2/2 3/3 4/4\n")).expect("write");
    let e = scene.load_positions(1).expect_err("quad").to_string();
    assert!(
        e.contains("frame_0001.obj") && e.contains("only triangles"),
        "{e}"
    );
    std::fs::write(&obj, format!("{text}f 1/1 2/2 999999/3\n")).expect("write");
    let e = scene.load_positions(1).expect_err("range").to_string();
    assert!(
        e.contains("frame_0001.obj") && e.contains("out of range"),
        "{e}"
    );

    // Same counts but faces in another order.
    let mut lines: Vec<&str> = text.lines().collect();
    let faces: Vec<usize> = (0..lines.len())
        .filter(|&i| lines[i].starts_with("f "))
        .collect();
    lines.swap(faces[0], faces[1]);
    std::fs::write(&obj, lines.join("\n")).expect("write");
    let e = scene.load_positions(1).expect_err("order").to_string();
    assert!(
        e.contains("frame_0001.obj") && e.contains("face 1 differs"),
        "{e}"
    );

    assert!(
        scene
            .load_positions(2)
            .expect_err("past the end")
            .to_string()
            .contains("out of range")
    );
}

#[test]
fn long_sequences_are_opened_lazily() {
    let dir = tempfile::tempdir().expect("tempdir");
    small_sample(dir.path(), 1, false);
    // Claim 10,000 frames: opening reads only scene.json and frame 0's mesh.
    edit_json(dir.path(), |v| v["frames"] = 10_000.into());
    let scene = Scene::open(dir.path()).expect("opens without reading every frame");
    assert_eq!(scene.frames(), 10_000);
    let e = scene
        .load_positions(9_999)
        .expect_err("missing")
        .to_string();
    assert!(e.contains("frame_9999.obj"), "{e}");
}
