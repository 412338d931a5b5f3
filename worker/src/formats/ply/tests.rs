use super::*;
use crate::formats::test_support::{data_file, fuzz};

/// A property declaration for [`build_ply`]: PLY type name and property name.
type Decl = (&'static str, &'static str);

const GAUSSIAN: [Decl; 14] = [
    ("float", "x"),
    ("float", "y"),
    ("float", "z"),
    ("float", "f_dc_0"),
    ("float", "f_dc_1"),
    ("float", "f_dc_2"),
    ("float", "opacity"),
    ("float", "scale_0"),
    ("float", "scale_1"),
    ("float", "scale_2"),
    ("float", "rot_0"),
    ("float", "rot_1"),
    ("float", "rot_2"),
    ("float", "rot_3"),
];

fn put(out: &mut Vec<u8>, type_name: &str, value: f64, big: bool) {
    macro_rules! bytes {
        ($v:expr) => {
            if big {
                $v.to_be_bytes().to_vec()
            } else {
                $v.to_le_bytes().to_vec()
            }
        };
    }
    let b = match type_name {
        "char" => bytes!(value as i8),
        "uchar" => bytes!(value as u8),
        "short" => bytes!(value as i16),
        "ushort" => bytes!(value as u16),
        "int" => bytes!(value as i32),
        "uint" => bytes!(value as u32),
        "float" => bytes!(value as f32),
        "double" => bytes!(value),
        other => panic!("{other}"),
    };
    out.extend(b);
}

/// Builds a PLY with one vertex element. A `list uchar int` property takes its values as
/// `[count, items…]` from the row.
fn build_ply(format: &str, decls: &[Decl], rows: &[Vec<f64>], trailer: &str) -> Vec<u8> {
    let mut out = format!(
        "ply\nformat {format} 1.0\ncomment test\nelement vertex {}\n",
        rows.len()
    );
    for (t, name) in decls {
        out.push_str(&format!("property {t} {name}\n"));
    }
    out.push_str(trailer);
    out.push_str("end_header\n");
    let mut out = out.into_bytes();
    for row in rows {
        let mut values = row.iter();
        for (t, _) in decls {
            if format == "ascii" {
                if *t == "list uchar int" {
                    let count = *values.next().unwrap();
                    out.extend(format!("{count} ").bytes());
                    for _ in 0..count as usize {
                        out.extend(format!("{} ", values.next().unwrap()).bytes());
                    }
                } else {
                    out.extend(format!("{} ", values.next().unwrap()).bytes());
                }
            } else {
                let big = format == "binary_big_endian";
                if *t == "list uchar int" {
                    let count = *values.next().unwrap();
                    put(&mut out, "uchar", count, big);
                    for _ in 0..count as usize {
                        put(&mut out, "int", *values.next().unwrap(), big);
                    }
                } else {
                    put(&mut out, t, *values.next().unwrap(), big);
                }
            }
        }
        if format == "ascii" {
            out.push(b'\n');
        }
    }
    out
}

fn gaussian_rows(n: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| (0..14).map(|j| (i * 14 + j) as f64 * 0.5 - 3.0).collect())
        .collect()
}

fn check_values(cloud: &GaussianCloud, rows: &[Vec<f64>]) {
    assert_eq!(cloud.len(), rows.len());
    for (i, r) in rows.iter().enumerate() {
        let r: Vec<f32> = r.iter().map(|&v| v as f32).collect();
        assert_eq!(cloud.positions[i], [r[0], r[1], r[2]]);
        assert_eq!(cloud.f_dc[i], [r[3], r[4], r[5]]);
        assert_eq!(cloud.opacity_raw[i], r[6]);
        assert_eq!(cloud.scale_raw[i], [r[7], r[8], r[9]]);
        assert_eq!(cloud.rotation_raw[i], [r[10], r[11], r[12], r[13]]);
    }
}

#[test]
fn all_three_encodings_read_the_same_values() {
    let rows = gaussian_rows(3);
    for format in ["binary_little_endian", "binary_big_endian", "ascii"] {
        let bytes = build_ply(format, &GAUSSIAN, &rows, "");
        let cloud = read_gaussian_ply(&bytes, "t.ply").unwrap_or_else(|e| panic!("{format}: {e}"));
        check_values(&cloud, &rows);
        assert_eq!(cloud.sh_degree, 0);
        assert!(cloud.f_rest.is_empty());
    }
}

#[test]
fn extra_properties_of_any_type_are_skipped_by_size() {
    // Interleave extras of every size, and a list, between the required properties.
    let mut decls: Vec<Decl> = vec![
        ("uchar", "red"),
        ("float", "nx"),
        ("float", "ny"),
        ("float", "nz"),
    ];
    decls.extend(&GAUSSIAN[..6]);
    decls.extend([
        ("double", "weight"),
        ("short", "s"),
        ("list uchar int", "ids"),
        ("uint", "u"),
    ]);
    decls.extend(&GAUSSIAN[6..]);
    decls.push(("char", "tail"));
    let rows = gaussian_rows(2);
    let with_extras: Vec<Vec<f64>> = rows
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let mut v = vec![200.0, 0.1, 0.2, 0.3];
            v.extend(&r[..6]);
            v.extend([1e300, -7.0, i as f64 + 1.0]);
            v.extend((0..=i).map(|k| k as f64 * 11.0));
            v.push(4e9);
            v.extend(&r[6..]);
            v.push(-5.0);
            v
        })
        .collect();
    for format in ["binary_little_endian", "binary_big_endian", "ascii"] {
        let bytes = build_ply(
            format,
            &decls,
            &with_extras,
            "element face 1\nproperty list uchar int vertex_indices\n",
        );
        let cloud = read_gaussian_ply(&bytes, "t.ply").unwrap_or_else(|e| panic!("{format}: {e}"));
        check_values(&cloud, &rows);
    }
}

#[test]
fn an_element_before_the_vertices_is_skipped() {
    let rows = gaussian_rows(2);
    let mut text =
        String::from("ply\nformat binary_little_endian 1.0\nelement camera 2\nproperty double f\n");
    text.push_str(&format!("element vertex {}\n", rows.len()));
    for (t, name) in GAUSSIAN {
        text.push_str(&format!("property {t} {name}\n"));
    }
    text.push_str("end_header\n");
    let mut bytes = text.into_bytes();
    bytes.extend([0u8; 16]);
    for row in &rows {
        for &v in row {
            bytes.extend((v as f32).to_le_bytes());
        }
    }
    check_values(&read_gaussian_ply(&bytes, "t.ply").unwrap(), &rows);
}

#[test]
fn a_huge_element_without_properties_costs_nothing() {
    let rows = gaussian_rows(1);
    let plain = build_ply("ascii", &GAUSSIAN, &rows, "");
    let text = String::from_utf8(plain).unwrap().replacen(
        "element vertex",
        "element nothing 18446744073709551615\nelement vertex",
        1,
    );
    check_values(&read_gaussian_ply(text.as_bytes(), "t.ply").unwrap(), &rows);
}

#[test]
fn sh_degree_is_inferred_and_round_trips() {
    let n = 3;
    let cloud = GaussianCloud {
        positions: (0..n).map(|i| [i as f32, 1.0, 2.0]).collect(),
        f_dc: vec![[0.1, 0.2, 0.3]; n],
        sh_degree: 2,
        f_rest: (0..n * 24).map(|i| i as f32 * 0.01).collect(),
        opacity_raw: vec![0.5; n],
        scale_raw: vec![[-1.0, -2.0, -3.0]; n],
        rotation_raw: vec![[1.0, 0.0, 0.5, 0.0]; n],
    };
    let bytes = write_gaussian_ply(&cloud);
    assert_eq!(read_gaussian_ply(&bytes, "t.ply").unwrap(), cloud);
    let info = read_ply_info(&bytes, "t.ply").unwrap();
    assert_eq!(
        (info.num_vertices, info.sh_degree, info.format),
        (3, Some(2), PlyFormat::BinaryLittleEndian)
    );
    assert_eq!(info.vertex_properties.len(), 3 + 3 + 3 + 24 + 1 + 3 + 4);
}

#[test]
fn an_f_rest_count_of_no_sh_degree_is_refused() {
    let mut decls = GAUSSIAN.to_vec();
    decls.extend([
        ("float", "f_rest_0"),
        ("float", "f_rest_1"),
        ("float", "f_rest_2"),
        ("float", "f_rest_3"),
    ]);
    let error = read_gaussian_ply(&build_ply("ascii", &decls, &[], ""), "t.ply").unwrap_err();
    assert!(error.problem.contains("got 4"), "{error}");
    let mut decls = GAUSSIAN.to_vec();
    decls.push(("float", "f_rest_1"));
    let error = read_gaussian_ply(&build_ply("ascii", &decls, &[], ""), "t.ply").unwrap_err();
    assert!(error.problem.contains("f_rest_0 is missing"), "{error}");
}

#[test]
fn a_missing_property_is_named() {
    let decls: Vec<Decl> = GAUSSIAN
        .iter()
        .copied()
        .filter(|d| d.1 != "scale_1")
        .collect();
    let error = read_gaussian_ply(&build_ply("binary_little_endian", &decls, &[], ""), "m.ply")
        .unwrap_err();
    assert_eq!(
        error.to_string(),
        "m.ply: expected vertex property 'scale_1', it is missing"
    );
}

#[test]
fn a_required_property_of_another_type_is_refused() {
    for wrong in ["uchar", "double"] {
        let decls: Vec<Decl> = GAUSSIAN
            .iter()
            .map(|&(t, n)| if n == "opacity" { (wrong, n) } else { (t, n) })
            .collect();
        let error = read_gaussian_ply(&build_ply("binary_little_endian", &decls, &[], ""), "o.ply")
            .unwrap_err();
        assert_eq!(
            error.problem,
            format!("property 'opacity': expected float, got {wrong}")
        );
    }
}

#[test]
fn a_truncated_body_says_what_was_expected() {
    let rows = gaussian_rows(4);
    let bytes = build_ply("binary_little_endian", &GAUSSIAN, &rows, "");
    let error = read_gaussian_ply(&bytes[..bytes.len() - 10], "t.ply").unwrap_err();
    assert_eq!(
        error.problem,
        "expected 4 vertices of 56 bytes (224 bytes) after the header, got 214 bytes"
    );
    let ascii = build_ply("ascii", &GAUSSIAN, &rows, "");
    let error = read_gaussian_ply(&ascii[..ascii.len() - 10], "t.ply").unwrap_err();
    assert!(
        error
            .problem
            .starts_with("expected 4 vertices, vertex 3 property"),
        "{error}"
    );
}

#[test]
fn not_a_ply_and_no_vertex_element_are_refused() {
    let error = read_gaussian_ply(b"solid cube\n", "a.stl").unwrap_err();
    assert!(error.problem.starts_with("expected a ply file"), "{error}");
    let bytes = b"ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n";
    let error = read_gaussian_ply(bytes, "f.ply").unwrap_err();
    assert_eq!(
        error.problem,
        "expected an element 'vertex', got elements [face]"
    );
    let error = read_gaussian_ply(
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n",
        "h.ply",
    )
    .unwrap_err();
    assert!(error.problem.starts_with("invalid ply header"), "{error}");
}

#[test]
fn repeated_property_names_are_refused() {
    let mut decls = GAUSSIAN.to_vec();
    decls.push(("float", "x"));
    let error = read_gaussian_ply(&build_ply("ascii", &decls, &[], ""), "t.ply").unwrap_err();
    assert!(error.problem.contains("repeats"), "{error}");
}

#[test]
fn real_donut_scene() {
    let Some(bytes) = data_file("donut_3dgs.ply") else {
        return;
    };
    let cloud = read_gaussian_ply(&bytes, "donut_3dgs.ply").unwrap();
    assert_eq!(cloud.len(), 45_624);
    assert_eq!(cloud.sh_degree, 0);
    let g = cloud.activate();
    let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    assert!(g.positions.iter().all(|p| finite(p)) && g.rgb.iter().all(|c| finite(c)));
    assert!(
        g.scales
            .iter()
            .all(|s| finite(s) && s.iter().all(|&x| x > 0.0))
    );
    assert!(g.opacities.iter().all(|&o| (0.0..=1.0).contains(&o)));
    assert!(
        g.rotations
            .iter()
            .all(|q| (q.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-5)
    );

    let error = read_gaussian_ply(&bytes[..bytes.len() / 2], "donut_3dgs.ply").unwrap_err();
    assert!(
        error
            .problem
            .starts_with("expected 45624 vertices of 56 bytes (2554944 bytes)"),
        "{error}"
    );
}

#[test]
fn real_playcanvas_compressed_ply_is_refused_clearly() {
    let Some(bytes) = data_file("guitar.compressed.ply") else {
        return;
    };
    let info = read_ply_info(&bytes, "guitar.compressed.ply").unwrap();
    assert!(info.is_playcanvas_compressed);
    assert_eq!(info.num_vertices, 90_854);
    assert_eq!(info.elements[0], ("chunk".to_string(), 355));
    let error = read_gaussian_ply(&bytes, "guitar.compressed.ply").unwrap_err();
    assert!(
        error.problem.contains("playcanvas compressed ply")
            && error.problem.contains("not supported")
    );
}

#[test]
fn fuzzed_plys_never_panic() {
    let rows = gaussian_rows(3);
    let mut decls = GAUSSIAN.to_vec();
    decls.push(("list uchar int", "ids"));
    let listed: Vec<Vec<f64>> = rows
        .iter()
        .map(|r| [r.as_slice(), &[2.0, 5.0, 6.0]].concat())
        .collect();
    for (seed, format) in ["binary_little_endian", "binary_big_endian", "ascii"]
        .into_iter()
        .enumerate()
    {
        let plain = build_ply(format, &GAUSSIAN, &rows, "");
        fuzz(&plain, 150, seed as u64, |b| read_gaussian_ply(b, "f.ply"));
        fuzz(&plain, 50, seed as u64 + 10, |b| read_ply_info(b, "f.ply"));
        let with_list = build_ply(
            format,
            &decls,
            &listed,
            "element face 1\nproperty float q\n",
        );
        fuzz(&with_list, 150, seed as u64 + 20, |b| {
            read_gaussian_ply(b, "f.ply")
        });
    }
}

/// Run with `cargo test --release -p nrgs-worker large_binary_ply -- --ignored --nocapture`.
#[test]
#[ignore = "timing check, meaningful in release"]
fn large_binary_ply_reads_fast() {
    let n = 1_000_000;
    let cloud = GaussianCloud {
        positions: vec![[1.0, 2.0, 3.0]; n],
        f_dc: vec![[0.1, 0.2, 0.3]; n],
        sh_degree: 3,
        f_rest: vec![0.5; n * 45],
        opacity_raw: vec![0.5; n],
        scale_raw: vec![[-1.0, -2.0, -3.0]; n],
        rotation_raw: vec![[1.0, 0.0, 0.0, 0.0]; n],
    };
    let bytes = write_gaussian_ply(&cloud);
    let start = std::time::Instant::now();
    let back = read_gaussian_ply(&bytes, "big.ply").unwrap();
    let elapsed = start.elapsed();
    eprintln!(
        "read {n} vertices ({} MB) in {elapsed:?}",
        bytes.len() / 1_000_000
    );
    assert_eq!(back.len(), n);
}
