//! Any text as an OBJ mesh: an error, or a topology whose indices are in
//! range and positions finite.

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(m) = fvv_core::mesh::parse_obj(&text) {
        let t = &m.topology;
        assert_eq!(m.positions.len(), t.vertex_count);
        assert!(t.tris.iter().flatten().all(|&i| (i as usize) < t.vertex_count));
        assert!(t.tri_uvs.iter().flatten().all(|&i| (i as usize) < t.uvs.len()));
        assert!(m.positions.iter().all(|p| p.is_finite()));
    }
});
