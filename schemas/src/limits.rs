//! The bounds on everything a request or a file can make the system do: each limit is a named
//! constant here, checked where the value first arrives (the scheduler for a run, the params'
//! `validate` for a stage, the readers for a file) and named in the error that refuses it.
//! docs/limits.md lists them with the reasons for their values.

/// Trials of one run after the grid and the seeds are expanded (the baseline not counted).
/// A 10 × 10 grid over 2 variants, 2 weightings and 2 seeds is 800.
pub const MAX_TRIALS_PER_RUN: u64 = 1_000;

/// Jobs one run may create (ingest and lift per scene, regularize and evaluate per trial and
/// scene, the baseline's evaluate). Its transaction stays short enough (about 4 s here for
/// the largest) that heartbeats of running jobs wait instead of failing.
pub const MAX_JOBS_PER_RUN: u64 = 10_000;

/// Scenes of one dataset (registered or synthesized).
pub const MAX_SCENES_PER_DATASET: usize = 1_000;

/// Seeds of one run.
pub const MAX_SEEDS_PER_RUN: usize = 100;

/// Values of one grid axis.
pub const MAX_GRID_AXIS_VALUES: usize = 100;

/// Hidden width of the regularize MLP.
pub const MAX_HIDDEN_WIDTH: u32 = 2_048;

/// Residual blocks of the regularize MLP.
pub const MAX_NUM_BLOCKS: u32 = 16;

/// Fourier frequencies of the positional encoding (2^15 is far past any scene's detail).
pub const MAX_PE_FREQUENCIES: u32 = 16;

/// Training epochs of one regularize job.
pub const MAX_EPOCHS: u32 = 10_000;

/// Samples per training step.
pub const MAX_BATCH_SIZE: u32 = 65_536;

/// Floats one training step may hold as activations: batch × width × layers (f32, 2 GiB).
pub const MAX_ACTIVATION_FLOATS: u64 = 512 << 20;

/// Weights of the regularize MLP (f32; with its gradients and Adam's two moments, 1 GiB).
pub const MAX_MLP_PARAMETERS: u64 = 64 << 20;

/// γ and λ_cos above this are refused: e^(−γ ṽ) is 0 for every Gaussian long before.
pub const MAX_LOSS_WEIGHT: f64 = 1e6;

/// Learning rates above this are refused.
pub const MAX_LEARNING_RATE: f64 = 10.0;

/// Edge of the evaluate stage's box and majority filters, in pixels.
pub const MAX_FILTER_SIZE: u32 = 1_024;

/// Gaussians per shard.
pub const MAX_ROWS_PER_SHARD: u32 = 16 << 20;

/// Dimension of a feature vector (LangSplat's CLIP features are 512).
pub const MAX_FEATURE_DIM: u32 = 4_096;

/// Bytes of one LERF label JSON file.
pub const MAX_LABEL_FILE_BYTES: usize = 64 << 20;

/// Objects (polygons) of one label file.
pub const MAX_LABEL_OBJECTS: usize = 10_000;

/// Vertices of one label polygon.
pub const MAX_POLYGON_VERTICES: usize = 100_000;

/// Characters of one text query (a label category, a relevancy query).
pub const MAX_QUERY_CHARS: usize = 1_024;

/// Bytes of an error message as stored and shown (a failure's, an API error's); longer ones
/// are clipped with [`clip`], so a multi-megabyte input echoed in a message never travels.
pub const MAX_MESSAGE_BYTES: usize = 8_192;

/// Characters of an input value quoted inside an error message.
pub const MAX_QUOTED_CHARS: usize = 200;

/// `text` cut to at most `max_bytes` bytes at a character boundary, with a note of how long it
/// was; unchanged when it fits.
pub fn clip(text: &str, max_bytes: usize) -> std::borrow::Cow<'_, str> {
    if text.len() <= max_bytes {
        return std::borrow::Cow::Borrowed(text);
    }
    let note = format!("… ({} bytes in all, clipped)", text.len());
    let mut end = max_bytes.saturating_sub(note.len());
    while end > 0 && !text.is_char_boundary(end) {
        end -= 1;
    }
    std::borrow::Cow::Owned(format!("{}{note}", &text[..end]))
}

/// A user's value for quoting in a message: Debug-escaped (control characters and NULs
/// visible) and cut at [`MAX_QUOTED_CHARS`] characters.
pub fn quote(value: &str) -> String {
    let count = value.chars().count();
    if count <= MAX_QUOTED_CHARS {
        return format!("{value:?}");
    }
    let head: String = value.chars().take(MAX_QUOTED_CHARS).collect();
    format!("{head:?}… ({count} characters in all)")
}

/// Refuses `value` above `max`, naming the field and the limit.
pub fn at_most<T: PartialOrd + std::fmt::Display>(
    field: &str,
    value: T,
    max: T,
    limit: &str,
) -> Result<(), String> {
    if value > max {
        return Err(format!(
            "{field} must be at most {max} ({limit}), got {value}"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clip_keeps_short_text_and_cuts_long_text_at_a_character_boundary() {
        assert_eq!(clip("short", 100), "short");
        let long = "é".repeat(10_000);
        let clipped = clip(&long, 1_000);
        assert!(clipped.len() <= 1_000, "{}", clipped.len());
        assert!(
            clipped.ends_with("(20000 bytes in all, clipped)"),
            "{clipped}"
        );
        assert!(clipped.starts_with("éé"));
    }

    #[test]
    fn quote_escapes_control_characters_and_cuts_long_values() {
        assert_eq!(quote("a\0b"), "\"a\\0b\"");
        let quoted = quote(&"x".repeat(1_000_000));
        assert!(quoted.len() < 300, "{}", quoted.len());
        assert!(quoted.ends_with("(1000000 characters in all)"));
    }

    #[test]
    fn at_most_names_the_field_and_the_limit() {
        assert!(at_most("epochs", 5, 10, "MAX_EPOCHS").is_ok());
        assert_eq!(
            at_most("epochs", 11, 10, "MAX_EPOCHS").unwrap_err(),
            "epochs must be at most 10 (MAX_EPOCHS), got 11"
        );
    }
}
