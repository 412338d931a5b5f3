//! `cameras.json` (worker/src/formats/cameras_json.rs).
#![no_main]
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    let _ = nrgs_worker::formats::cameras_json::read_cameras_json(bytes, "cameras.json");
});
