//! A LERF-OVS label file, then its masks and boxes (the mask fill is bounded by MAX_PIXELS,
//! so only small images are filled here).
#![no_main]
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    let Ok(labels) = nrgs_worker::formats::lerf_labels::read_lerf_labels(bytes, "frame.json")
    else {
        return;
    };
    if u64::from(labels.width) * u64::from(labels.height) <= 1 << 16 {
        for category in labels.categories() {
            let mask = labels.category_mask(category);
            assert_eq!(mask.len(), labels.width as usize * labels.height as usize);
            let _ = labels.category_bboxes(category);
        }
    }
});
