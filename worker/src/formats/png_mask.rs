//! PNG masks in, PNG images out (the render CLI's previews).

use super::FormatError;

/// The largest mask, in pixels, this reader decodes.
pub const MAX_PIXELS: u64 = 1 << 28;

/// A binary mask: `height × width` row-major values, each 0 or 1.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// 0/1 per pixel, row-major.
    pub data: Vec<u8>,
}

/// Reads a PNG as a 0/1 mask: a pixel is 1 when any colour sample is nonzero (the gray
/// value, any of R G B, or the palette index, at any bit depth including 16); alpha is
/// ignored, so a transparent black pixel and an opaque black one are both 0.
pub fn read_png_mask(bytes: &[u8], file: &str) -> Result<Mask, FormatError> {
    let error = |problem: String| FormatError::new(file, problem);
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder
        .read_info()
        .map_err(|e| error(format!("expected a png image: {e}")))?;
    let (width, height) = reader.info().size();
    if u64::from(width) * u64::from(height) > MAX_PIXELS {
        return Err(error(format!(
            "expected a mask of at most 2^28 pixels, got {width}×{height}"
        )));
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| error("image too large to decode".into()))?;
    let mut buffer = vec![0u8; size];
    let frame = reader
        .next_frame(&mut buffer)
        .map_err(|e| error(format!("cannot decode the png image: {e}")))?;
    let (samples, colour_samples) = match frame.color_type {
        png::ColorType::Grayscale | png::ColorType::Indexed => (1, 1),
        png::ColorType::GrayscaleAlpha => (2, 1),
        png::ColorType::Rgb => (3, 3),
        png::ColorType::Rgba => (4, 3),
    };
    let bits = frame.bit_depth as usize;
    let (w, h) = (width as usize, height as usize);
    let mut data = vec![0u8; w * h];
    for (y, out_row) in data.chunks_exact_mut(w.max(1)).enumerate().take(h) {
        let row = buffer
            .get(y * frame.line_size..(y + 1) * frame.line_size)
            .unwrap_or_default();
        for (x, out) in out_row.iter_mut().enumerate() {
            let nonzero = (0..colour_samples).any(|s| sample_nonzero(row, x * samples + s, bits));
            *out = u8::from(nonzero);
        }
    }
    Ok(Mask {
        width,
        height,
        data,
    })
}

/// Whether sample `index` of a packed row (`bits` per sample, big-endian bit order) is not 0.
fn sample_nonzero(row: &[u8], index: usize, bits: usize) -> bool {
    if bits >= 8 {
        let bytes = bits / 8;
        return row
            .get(index * bytes..(index + 1) * bytes)
            .is_some_and(|s| s.iter().any(|&b| b != 0));
    }
    let bit = index * bits;
    let shift = 8 - bits - bit % 8;
    row.get(bit / 8)
        .is_some_and(|&byte| (byte >> shift) & ((1 << bits) - 1) != 0)
}

/// Encodes 8-bit RGB (`width × height × 3` bytes) as PNG.
pub fn write_png_rgb8(width: u32, height: u32, rgb: &[u8]) -> Result<Vec<u8>, FormatError> {
    write_png(width, height, rgb, png::ColorType::Rgb, 3)
}

/// Encodes 8-bit gray (`width × height` bytes) as PNG.
pub fn write_png_gray8(width: u32, height: u32, gray: &[u8]) -> Result<Vec<u8>, FormatError> {
    write_png(width, height, gray, png::ColorType::Grayscale, 1)
}

fn write_png(
    width: u32,
    height: u32,
    data: &[u8],
    color: png::ColorType,
    channels: u64,
) -> Result<Vec<u8>, FormatError> {
    let error = |problem: String| FormatError::new("<png writer>", problem);
    let expected = u64::from(width) * u64::from(height) * channels;
    if expected != data.len() as u64 || width == 0 || height == 0 {
        return Err(error(format!(
            "expected {expected} bytes for a positive {width}×{height} image of {channels} channels, got {}",
            data.len()
        )));
    }
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width, height);
    encoder.set_color(color);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| error(e.to_string()))?;
    writer
        .write_image_data(data)
        .map_err(|e| error(e.to_string()))?;
    writer.finish().map_err(|e| error(e.to_string()))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formats::test_support::fuzz;

    fn encode(
        width: u32,
        height: u32,
        color: png::ColorType,
        depth: png::BitDepth,
        data: &[u8],
        palette: Option<Vec<u8>>,
    ) -> Vec<u8> {
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(color);
        encoder.set_depth(depth);
        if let Some(palette) = palette {
            encoder.set_palette(palette);
        }
        let mut writer = encoder.write_header().unwrap();
        writer.write_image_data(data).unwrap();
        writer.finish().unwrap();
        out
    }

    const EXPECTED: [u8; 6] = [0, 1, 1, 0, 0, 1];

    /// Colour type, bit depth, packed rows, palette.
    type Case = (png::ColorType, png::BitDepth, Vec<u8>, Option<Vec<u8>>);

    #[test]
    fn every_colour_type_and_depth_gives_the_same_mask() {
        use png::{BitDepth::*, ColorType::*};
        let cases: Vec<Case> = vec![
            (Grayscale, Eight, vec![0, 255, 1, 0, 0, 128], None),
            (
                Grayscale,
                Sixteen,
                vec![0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 255, 255],
                None,
            ),
            // 1-bit rows are padded to a byte: row 0 = 0b011_00000, row 1 = 0b001_00000.
            (Grayscale, One, vec![0b0110_0000, 0b0010_0000], None),
            (
                Indexed,
                Four,
                vec![0x01, 0x20, 0x00, 0x30],
                Some(vec![0, 0, 0, 9, 9, 9, 10, 10, 10, 11, 11, 11]),
            ),
            (
                GrayscaleAlpha,
                Eight,
                vec![0, 255, 7, 255, 9, 0, 0, 0, 0, 255, 3, 0],
                None,
            ),
            (
                Rgb,
                Eight,
                vec![0, 0, 0, 0, 0, 1, 5, 0, 0, 0, 0, 0, 0, 0, 0, 0, 9, 0],
                None,
            ),
            (
                Rgba,
                Eight,
                vec![
                    0, 0, 0, 255, 0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 255, 0, 0, 1, 0,
                ],
                None,
            ),
        ];
        for (color, depth, data, palette) in cases {
            let bytes = encode(3, 2, color, depth, &data, palette);
            let mask = read_png_mask(&bytes, "m.png")
                .unwrap_or_else(|e| panic!("{color:?} {depth:?}: {e}"));
            assert_eq!((mask.width, mask.height), (3, 2));
            assert_eq!(mask.data, EXPECTED, "{color:?} {depth:?}");
        }
    }

    #[test]
    fn writers_round_trip_and_check_sizes() {
        let gray = write_png_gray8(3, 2, &[0, 9, 9, 0, 0, 9]).unwrap();
        assert_eq!(read_png_mask(&gray, "g.png").unwrap().data, EXPECTED);
        let rgb = write_png_rgb8(1, 2, &[0, 0, 0, 0, 0, 7]).unwrap();
        assert_eq!(read_png_mask(&rgb, "c.png").unwrap().data, [0, 1]);
        let error = write_png_rgb8(2, 2, &[0; 11]).unwrap_err();
        assert!(error.problem.contains("expected 12 bytes"), "{error}");
    }

    #[test]
    fn non_png_and_corrupt_files_are_refused_naming_the_file() {
        let error = read_png_mask(b"GIF89a", "m.gif").unwrap_err();
        assert_eq!(error.file, "m.gif");
        assert!(error.problem.starts_with("expected a png image"), "{error}");
        let bytes = write_png_gray8(3, 2, &[0, 9, 9, 0, 0, 9]).unwrap();
        let error = read_png_mask(&bytes[..bytes.len() - 20], "t.png").unwrap_err();
        assert!(
            error.problem.starts_with("cannot decode")
                || error.problem.starts_with("expected a png"),
            "{error}"
        );
    }

    #[test]
    fn fuzzed_pngs_never_panic() {
        let bytes = encode(
            5,
            4,
            png::ColorType::Indexed,
            png::BitDepth::Two,
            &[0x1b, 0x00, 0xe4, 0x00, 0x00, 0x00, 0xff, 0xc0],
            Some(vec![0; 12]),
        );
        fuzz(&bytes, 300, 11, |b| read_png_mask(b, "f.png"));
    }
}
