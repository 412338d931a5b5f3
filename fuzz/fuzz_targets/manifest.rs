//! A manifest as the store holds it, and the artifact location it must match.
#![no_main]
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    if let Ok(manifest) = serde_json::from_slice::<nrgs_schemas::Manifest>(bytes) {
        let _ = manifest.location.manifest_key();
        let _ = manifest.shards_of("gaussians").count();
        let _ = serde_json::to_vec(&manifest).unwrap();
    }
});
