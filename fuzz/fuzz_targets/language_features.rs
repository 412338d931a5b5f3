//! A LangSplat `_f.npy` / `_s.npy` pair (split at the first byte's fraction of the input).
#![no_main]
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    let Some((&split, rest)) = bytes.split_first() else { return };
    let at = (usize::from(split) * rest.len()) / 255;
    let (features, segments) = rest.split_at(at.min(rest.len()));
    for dim in [4, 512] {
        let _ = nrgs_worker::formats::langsplat::read_language_features(
            features,
            "frame_f.npy",
            segments,
            "frame_s.npy",
            dim,
        );
    }
});
