//! An `.npz` archive, and the gsplat garden reader over it (worker/src/formats).
#![no_main]
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    let _ = nrgs_worker::formats::npy::read_npz(bytes, "fuzz.npz");
    let _ = nrgs_worker::formats::gsplat_npz::read_gsplat_npz(bytes, "fuzz.npz", 0);
});
