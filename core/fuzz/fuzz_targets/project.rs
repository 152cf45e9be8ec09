//! Any bytes as a project's `project.json` beside one valid 8×8 label map
//! (`labels/frame_0000.g1.png`): `project::load_salvaging` must refuse it
//! or load maps that fit the project.

#![no_main]

use libfuzzer_sys::fuzz_target;

use fvv_core::labels::{LabelMap, write_label_png};
use fvv_core::project::{Slot, load_salvaging};

fuzz_target!(|data: &[u8]| {
    let Ok(dir) = tempfile::tempdir() else { return };
    let labels = dir.path().join("labels");
    if std::fs::create_dir_all(&labels).is_err() {
        return;
    }
    let mut m = LabelMap::new(8, 8);
    m.ids[3] = 1;
    if write_label_png(&labels.join("frame_0000.g1.png"), &m).is_err() {
        return;
    }
    if std::fs::write(dir.path().join("project.json"), data).is_err() {
        return;
    }
    if let Ok((p, _damaged)) = load_salvaging(dir.path(), Slot::Main) {
        for (map, _) in p.labels.values() {
            assert_eq!((map.width, map.height), (p.uv_size, p.uv_size));
        }
    }
});
