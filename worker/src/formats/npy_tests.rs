use super::*;
use crate::formats::test_support::{data_file, fuzz};

/// An npy file written by hand: version 1.0 header padded to 64 bytes, then `data`.
fn npy_bytes(descr: &str, fortran: bool, shape: &str, data: &[u8]) -> Vec<u8> {
    let order = if fortran { "True" } else { "False" };
    npy_with_header(
        &format!("{{'descr': '{descr}', 'fortran_order': {order}, 'shape': {shape}, }}"),
        data,
    )
}

/// An npy file of the header dict `dict` as written, padded as numpy pads it, then `data`.
fn npy_with_header(dict: &str, data: &[u8]) -> Vec<u8> {
    let mut dict = dict.to_string();
    while !(10 + dict.len() + 1).is_multiple_of(64) {
        dict.push(' ');
    }
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((dict.len() as u16).to_le_bytes());
    out.extend(dict.as_bytes());
    out.extend(data);
    out
}

fn small_npz() -> Vec<u8> {
    use npyz::zip::{CompressionMethod, write::FileOptions};
    let mut npz = npyz::npz::NpzWriter::new(std::io::Cursor::new(Vec::new()));
    let stored = FileOptions::default().compression_method(CompressionMethod::Stored);
    let mut a = npz
        .array::<f32>("points", stored)
        .unwrap()
        .default_dtype()
        .shape(&[2, 3])
        .begin_nd()
        .unwrap();
    a.extend([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
    a.finish().unwrap();
    let deflated = FileOptions::default().compression_method(CompressionMethod::Deflated);
    let mut b = npz
        .array::<i64>("width", deflated)
        .unwrap()
        .default_dtype()
        .shape(&[])
        .begin_nd()
        .unwrap();
    b.push(&648).unwrap();
    b.finish().unwrap();
    npz.zip_writer().finish().unwrap().into_inner()
}

#[test]
fn written_arrays_read_back() {
    let data: Vec<f32> = (0..6).map(|i| i as f32 * 0.5 - 1.0).collect();
    let bytes = write_npy_f32(&[2, 3], &data).unwrap();
    let array = read_npy(&bytes, "r.npy").unwrap();
    assert_eq!(
        (array.shape.as_slice(), array.as_f32()),
        (&[2, 3][..], Some(&data[..]))
    );
    assert_eq!(array.dtype_name(), "float32");

    let bytes = write_npy_u8(&[3], &[0, 7, 255]).unwrap();
    assert_eq!(
        read_npy(&bytes, "a.npy").unwrap().data,
        NdData::U8(vec![0, 7, 255])
    );
    let empty = read_npy(&write_npy_f32(&[0, 4], &[]).unwrap(), "e.npy").unwrap();
    assert_eq!((empty.shape.clone(), empty.len()), (vec![0, 4], 0));
    let scalar = read_npy(&write_npy_f32(&[], &[2.5]).unwrap(), "s.npy").unwrap();
    assert_eq!((scalar.shape.len(), scalar.to_f64_vec()), (0, vec![2.5]));

    let error = write_npy_f32(&[2, 2], &[1.0]).unwrap_err();
    assert!(error.problem.contains("got 1"), "{error}");
}

#[test]
fn every_supported_dtype_and_byte_order_decodes() {
    let cases: Vec<(&str, Vec<u8>, Vec<f64>)> = vec![
        ("|b1", vec![0, 1, 1], vec![0.0, 1.0, 1.0]),
        ("|i1", vec![0xff, 5, 0x80], vec![-1.0, 5.0, -128.0]),
        (
            "<i2",
            [-2i16, 3, 300]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
            vec![-2.0, 3.0, 300.0],
        ),
        (
            ">i4",
            [-2i32, 3, 1 << 20]
                .iter()
                .flat_map(|v| v.to_be_bytes())
                .collect(),
            vec![-2.0, 3.0, 1048576.0],
        ),
        (
            "<i8",
            [-2i64, 3, 4].iter().flat_map(|v| v.to_le_bytes()).collect(),
            vec![-2.0, 3.0, 4.0],
        ),
        ("|u1", vec![0, 128, 255], vec![0.0, 128.0, 255.0]),
        (
            ">u2",
            [1u16, 2, 65535]
                .iter()
                .flat_map(|v| v.to_be_bytes())
                .collect(),
            vec![1.0, 2.0, 65535.0],
        ),
        (
            "<u4",
            [1u32, 2, 3].iter().flat_map(|v| v.to_le_bytes()).collect(),
            vec![1.0, 2.0, 3.0],
        ),
        (
            "<u8",
            [1u64, 2, 3].iter().flat_map(|v| v.to_le_bytes()).collect(),
            vec![1.0, 2.0, 3.0],
        ),
        (
            "<f2",
            [0x3c00u16, 0xc000, 0]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
            vec![1.0, -2.0, 0.0],
        ),
        (
            ">f4",
            [1.5f32, -2.0, 0.25]
                .iter()
                .flat_map(|v| v.to_be_bytes())
                .collect(),
            vec![1.5, -2.0, 0.25],
        ),
        (
            "<f8",
            [1.5f64, -2.0, 1e300]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
            vec![1.5, -2.0, 1e300],
        ),
    ];
    for (descr, data, expected) in cases {
        let array = read_npy(&npy_bytes(descr, false, "(3,)", &data), "d.npy")
            .unwrap_or_else(|e| panic!("{descr}: {e}"));
        assert_eq!(array.shape, vec![3]);
        assert_eq!(array.to_f64_vec(), expected, "{descr}");
    }
}

#[test]
fn unsupported_dtypes_are_named_with_the_supported_list() {
    let complex = npy_bytes("<c8", false, "(2,)", &[0; 16]);
    let error = read_npy(&complex, "c.npy").unwrap_err();
    assert_eq!(error.file, "c.npy");
    assert!(
        error
            .problem
            .starts_with("unsupported dtype complex64 ('<c8'); supported: bool, int8"),
        "{error}"
    );
    for (descr, name) in [
        ("|O", "object"),
        ("<U3", "str"),
        ("|S4", "bytes"),
        ("<f16", "float128"),
    ] {
        let error = read_npy(&npy_bytes(descr, false, "(1,)", &[0; 16]), "x.npy").unwrap_err();
        assert!(
            error
                .problem
                .starts_with(&format!("unsupported dtype {name}")),
            "{descr}: {error}"
        );
    }
}

#[test]
fn fortran_order_truncation_and_corrupt_headers_are_refused() {
    let data = [0u8; 24];
    let error = read_npy(&npy_bytes("<f4", true, "(2, 3)", &data), "f.npy").unwrap_err();
    assert!(error.problem.contains("fortran order"), "{error}");
    let error = read_npy(&npy_bytes("<f4", false, "(2, 3)", &data[..20]), "t.npy").unwrap_err();
    assert_eq!(
        error.problem,
        "expected 24 bytes of <f4 data for shape (2, 3), got 20 bytes"
    );
    let error = read_npy(
        &npy_bytes("<f4", false, "(1099511627776, 1099511627776)", &data),
        "h.npy",
    )
    .unwrap_err();
    assert!(error.problem.contains("at most 2^48"), "{error}");
    let mut long_header = b"\x93NUMPY\x02\x00".to_vec();
    long_header.extend(u32::MAX.to_le_bytes());
    let error = read_npy(&long_header, "l.npy").unwrap_err();
    assert!(
        error
            .problem
            .starts_with("expected a header of 4294967295 bytes"),
        "{error}"
    );
    assert!(
        read_npy(b"PK\x03\x04", "z.npy")
            .unwrap_err()
            .problem
            .starts_with("expected an npy file")
    );
}

/// Found by fuzzing (`language_features` and `npy`, 10-minute runs): a header of many unclosed
/// `[` or `{` kept the parser busy for longer than libFuzzer's 10 s timeout (22 levels: 15 s,
/// doubling with each level). Deep headers are refused at once, naming the limit; a header as numpy
/// writes it, and a structured dtype's, are not.
#[test]
fn deeply_nested_headers_are_refused_at_once() {
    let data = [0u8; 8];
    // `[` (the language_features run) and `{` (the npy run) alike.
    for (depth, open) in [(9, "["), (22, "["), (70, "["), (40, "{")] {
        let descr = format!("<f4', {}'x", open.repeat(depth));
        let started = std::time::Instant::now();
        let error = read_npy(&npy_bytes(&descr, false, "(2,)", &data), "deep.npy").unwrap_err();
        assert!(
            started.elapsed() < std::time::Duration::from_millis(500),
            "{depth} levels took {:?}",
            started.elapsed()
        );
        assert!(error.problem.contains("MAX_HEADER_DEPTH"), "{error}");
        // The dict, the open brackets and the shape tuple inside them.
        assert!(
            error.problem.contains(&format!("got {}", depth + 2)),
            "{error}"
        );
    }
    // numpy's own headers are 2 deep; a structured dtype's 4: not refused for depth.
    assert!(read_npy(&npy_bytes("<f4", false, "(2,)", &data), "ok.npy").is_ok());
    let structured = "{'descr': [('a', '<f4', (2,))], 'fortran_order': False, 'shape': (1,), }";
    let error = read_npy(&npy_with_header(structured, &data), "s.npy").unwrap_err();
    assert!(!error.problem.contains("MAX_HEADER_DEPTH"), "{error}");
}

#[test]
fn npz_arrays_are_named_without_extension() {
    let arrays = read_npz(&small_npz(), "s.npz").unwrap();
    assert_eq!(arrays.keys().collect::<Vec<_>>(), ["points", "width"]);
    assert_eq!(arrays["points"].shape, vec![2, 3]);
    assert_eq!(arrays["width"].scalar_i64(), Some(648));
    let error = read_npz(b"not a zip", "n.npz").unwrap_err();
    assert!(
        error.problem.starts_with("expected an npz (zip) archive"),
        "{error}"
    );
}

#[test]
fn an_error_inside_an_npz_names_the_array() {
    use npyz::zip::write::{FileOptions, ZipWriter};
    use std::io::Write;
    let mut zip = ZipWriter::new(std::io::Cursor::new(Vec::new()));
    zip.start_file("bad.npy", FileOptions::default()).unwrap();
    zip.write_all(&npy_bytes("<c16", false, "(1,)", &[0; 16]))
        .unwrap();
    let bytes = zip.finish().unwrap().into_inner();
    let error = read_npz(&bytes, "b.npz").unwrap_err();
    assert_eq!(error.file, "b.npz:bad");
    assert!(
        error.problem.starts_with("unsupported dtype complex128"),
        "{error}"
    );
}

#[test]
fn real_gsplat_garden_npz() {
    let Some(bytes) = data_file("gsplat_test_garden.npz") else {
        return;
    };
    let arrays = read_npz(&bytes, "gsplat_test_garden.npz").unwrap();
    let means = &arrays["means3d"];
    means
        .expect_shape("means3d", &[Some(138_766), Some(3)])
        .unwrap();
    assert!(means.as_f32().unwrap().iter().all(|v| v.is_finite()));
    assert_eq!(arrays["colors"].dtype_name(), "uint8");
    assert_eq!(arrays["colors"].shape, vec![138_766, 3]);
    assert_eq!(arrays["viewmats"].shape, vec![3, 4, 4]);
    assert_eq!(arrays["Ks"].shape, vec![3, 3, 3]);
    assert_eq!(arrays["width"].scalar_i64(), Some(648));
    assert_eq!(arrays["height"].scalar_i64(), Some(420));
    let error = arrays["Ks"]
        .expect_shape("Ks", &[None, Some(4), Some(4)])
        .unwrap_err();
    assert_eq!(error.problem, "expected shape (any, 4, 4), got (3, 3, 3)");
}

#[test]
fn fuzzed_npy_and_npz_never_panic() {
    let npy = write_npy_f32(&[2, 3], &[1.0; 6]).unwrap();
    fuzz(&npy, 300, 1, |b| read_npy(b, "f.npy"));
    fuzz(&npy_bytes(">i2", false, "(3,)", &[0; 6]), 100, 2, |b| {
        read_npy(b, "f.npy")
    });
    fuzz(&small_npz(), 300, 3, |b| read_npz(b, "f.npz"));
}
