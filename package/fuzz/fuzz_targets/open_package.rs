//! Any bytes: the reader must refuse them with an error or read every
//! chunk of the package they hold, and never panic.
//!
//! Seed the corpus with the tests' sample package (and real exports) for
//! deeper runs:
//!
//! ```sh
//! FVV_FUZZ_SEED_DIR=package/fuzz/corpus/open_package \
//!     cargo test -p fvv-package --test fuzz
//! cd package/fuzz && cargo +nightly fuzz run open_package
//! ```

#![no_main]

use std::io::Cursor;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(mut package) = fvv_package::Package::from_reader(Cursor::new(data)) {
        let _ = package.verify();
    }
    // The KTX2 parser on its own, for texture chunks taken out of packages.
    let _ = fvv_package::ktx2::parse_ktx2(data);
});
