//! COLMAP `cameras.txt` and `images.txt`.
#![no_main]
use nrgs_worker::formats::colmap;
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    let _ = colmap::read_cameras_txt(bytes, "cameras.txt");
    let _ = colmap::read_images_txt(bytes, "images.txt");
});
