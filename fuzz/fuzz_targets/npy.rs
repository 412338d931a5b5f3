//! One `.npy` array (worker/src/formats/npy.rs).
#![no_main]
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    if let Ok(array) = nrgs_worker::formats::npy::read_npy(bytes, "fuzz.npy") {
        assert_eq!(array.len(), array.shape.iter().product::<usize>());
    }
});
