//! Object storage from a URL, Parquet shards and the artifact commit protocol.
