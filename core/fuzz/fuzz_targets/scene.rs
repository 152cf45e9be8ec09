//! Any bytes as a scene folder: up to the first NUL, `scene.json`; after
//! it, frame 0's OBJ. `Scene::open` must refuse it or open a scene whose
//! cameras and topology hold together.

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (json, obj) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &b""[..]),
    };
    let Ok(dir) = tempfile::tempdir() else { return };
    let write = |rel: &str, bytes: &[u8]| {
        let p = dir.path().join(rel);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).ok();
        }
        std::fs::write(p, bytes).ok();
    };
    write("scene.json", json);
    // Where the shared scenes and the built-in sample keep their meshes.
    write("meshes/frame_0000.obj", obj);
    if let Ok(scene) = fvv_core::scene::Scene::open(dir.path()) {
        let t = &scene.topology;
        assert!(t.tris.iter().flatten().all(|&i| (i as usize) < t.vertex_count));
        assert!(!scene.capture.is_empty());
        assert!(scene.cameras.iter().all(|c| c.width > 0 && c.height > 0));
    }
});
