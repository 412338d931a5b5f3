//! A PNG mask (worker/src/formats/png_mask.rs).
#![no_main]
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    let _ = nrgs_worker::formats::png_mask::read_png_mask(bytes, "mask.png");
});
