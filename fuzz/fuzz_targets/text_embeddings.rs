//! The text-embeddings Parquet file (any compression).
#![no_main]
libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    let bytes = bytes::Bytes::copy_from_slice(bytes);
    let _ = nrgs_worker::formats::text_embeddings::read_text_embeddings(
        bytes.clone(),
        "text_embeddings.parquet",
        None,
    );
    let _ = nrgs_worker::formats::text_embeddings::read_text_embeddings(
        bytes,
        "text_embeddings.parquet",
        Some(512),
    );
});
