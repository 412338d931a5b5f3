//! PLY: the header, then a 3DGS cloud (worker/src/formats/ply).
#![no_main]
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    let _ = nrgs_worker::formats::ply::read_ply_info(bytes, "fuzz.ply");
    let _ = nrgs_worker::formats::ply::read_gaussian_ply(bytes, "fuzz.ply");
});
