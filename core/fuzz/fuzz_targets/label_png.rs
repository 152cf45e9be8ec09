//! Any bytes as a label PNG: an error, or a map whose ids fill its size.

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = fvv_core::labels::decode_label_png(std::io::Cursor::new(data), "fuzz") {
        assert_eq!(m.ids.len(), m.width as usize * m.height as usize);
    }
});
