//! COLMAP `cameras.bin` and `images.bin`, and the cameras made of them.
#![no_main]
use nrgs_worker::formats::colmap;
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    // The first byte splits the input into a cameras and an images file.
    let Some((&split, rest)) = bytes.split_first() else { return };
    let at = (usize::from(split) * rest.len()) / 255;
    let (cameras, images) = rest.split_at(at.min(rest.len()));
    let cameras = colmap::read_cameras_bin(cameras, "cameras.bin");
    let images = colmap::read_images_bin(images, "images.bin");
    if let (Ok(cameras), Ok(images)) = (cameras, images) {
        let tests = std::collections::HashSet::new();
        for rule in [
            nrgs_schemas::stage::PrincipalPoint::ImageCentre,
            nrgs_schemas::stage::PrincipalPoint::AsStored,
        ] {
            let _ = colmap::colmap_cameras(&cameras, &images, rule, &tests);
        }
    }
});
