use super::*;
use crate::formats::npy::write_npy_u8;
use crate::formats::test_support::{data_dir, fuzz, python_has, python_script};

/// Fills one polygon into a fresh mask and renders it as rows of '#' and '.'.
fn filled(width: usize, height: usize, polygon: &[[i64; 2]]) -> Vec<String> {
    let mut mask = vec![0; width * height];
    fill_polygon(&mut mask, width, height, polygon);
    mask.chunks(width)
        .map(|row| {
            row.iter()
                .map(|&v| if v == 1 { '#' } else { '.' })
                .collect()
        })
        .collect()
}

#[test]
fn a_right_triangle_fills_interior_and_edges() {
    assert_eq!(
        filled(6, 6, &[[0, 0], [4, 0], [0, 4]]),
        ["#####.", "####..", "###...", "##....", "#.....", "......"]
    );
}

#[test]
fn a_square_fills_its_closed_block() {
    assert_eq!(
        filled(5, 5, &[[1, 1], [3, 1], [3, 3], [1, 3]]),
        [".....", ".###.", ".###.", ".###.", "....."]
    );
}

#[test]
fn a_concave_u_keeps_its_notch_open() {
    let u = [
        [0, 0],
        [4, 0],
        [4, 4],
        [3, 4],
        [3, 1],
        [1, 1],
        [1, 4],
        [0, 4],
    ];
    assert_eq!(
        filled(5, 6, &u),
        ["#####", "#####", "##.##", "##.##", "##.##", "....."]
    );
}

#[test]
fn a_slanted_edge_adds_its_bresenham_pixels() {
    // Edge (0,0)→(6,2) is drawn at (0,0) (1,0) (2,1) (3,1) (4,1) (5,2) (6,2); the interior of
    // row 1 by the even-odd rule is x < 3. (4,1) lies outside the true triangle but on the
    // drawn edge, as with OpenCV.
    assert_eq!(
        filled(7, 3, &[[0, 0], [6, 2], [0, 2]]),
        ["##.....", "#####..", "#######"]
    );
}

/// Triangles with slanted edges, with the pixels `cv2.fillPoly` (5.1) gives them: rounding of
/// the fixed-point edges and OpenCV's Bresenham ties included.
#[test]
fn slanted_triangles_fill_as_opencv_does() {
    // The right edge crosses rows 1, 3, 5, 7 exactly half way between two pixels: the pixel
    // to the right stays out (OpenCV 4.10 took it).
    assert_eq!(
        filled(6, 9, &[[0, 0], [4, 8], [0, 8]]),
        [
            "#.....", "#.....", "##....", "##....", "###...", "###...", "####..", "####..",
            "#####.",
        ]
    );
    // A vertex above the image: its two edges are clipped first.
    assert_eq!(
        filled(12, 10, &[[5, -6], [10, 8], [0, 8]]),
        [
            "...#####....",
            "...#####....",
            "..#######...",
            "..#######...",
            ".########...",
            ".#########..",
            ".#########..",
            "###########.",
            "###########.",
            "............",
        ]
    );
    assert_eq!(
        filled(8, 8, &[[0, 0], [7, 3], [2, 7]]),
        [
            "##......", "####....", ".#####..", ".#######", ".######.", ".#####..", "..##....",
            "..#.....",
        ]
    );
    assert_eq!(
        filled(8, 8, &[[1, 0], [2, 7], [6, 7]]),
        [
            ".#......", ".##.....", ".##.....", ".###....", "..###...", "..####..", "..####..",
            "..#####.",
        ]
    );
}

#[test]
fn polygons_are_clipped_to_the_image() {
    assert_eq!(
        filled(4, 4, &[[-2, -2], [2, -2], [2, 2], [-2, 2]]),
        ["###.", "###.", "###.", "...."]
    );
    assert_eq!(
        filled(3, 2, &[[-100, -100], [100, -100], [100, 100], [-100, 100]]),
        ["###", "###"]
    );
    assert_eq!(
        filled(3, 2, &[[10, 10], [20, 10], [20, 20]]),
        ["...", "..."]
    );
}

const LABEL: &str = r#"{
  "info": {"name": "frame_00006.jpg", "width": 6, "height": 5, "depth": 3, "note": ""},
  "objects": [
    {"category": "cup", "group": 1, "segmentation": [[0.9, 0.2], [2.7, 0.0], [2.0, 2.99]], "bbox": [0.5, 0.0, 2.5, 3.0], "iscrowd": 0},
    {"category": "spoon", "segmentation": [[4, 3], [5, 3], [5, 4], [4, 4]], "bbox": [4.0, 3.0, 5.0, 4.0]},
    {"category": "cup", "segmentation": [[5, 0], [5, 0], [5, 1]], "bbox": [5, 0, 5, 1], "area": 1.0}
  ]
}"#;

#[test]
fn a_label_file_groups_objects_by_category() {
    let labels = read_lerf_labels(LABEL.as_bytes(), "frame_00006.json").unwrap();
    assert_eq!(
        (labels.stem(), labels.width, labels.height),
        ("frame_00006", 6, 5)
    );
    assert_eq!(labels.categories(), ["cup", "spoon"]);
    // Coordinates truncate: (0.9, 0.2) → (0, 0), (2.7, 0) → (2, 0), (2.0, 2.99) → (2, 2).
    assert_eq!(labels.objects[0].polygon, vec![[0, 0], [2, 0], [2, 2]]);
    let rows = |mask: Vec<u8>| -> Vec<String> {
        mask.chunks(6)
            .map(|r| r.iter().map(|&v| if v == 1 { '#' } else { '.' }).collect())
            .collect()
    };
    assert_eq!(
        rows(labels.category_mask("cup")),
        ["###..#", ".##..#", "..#...", "......", "......"]
    );
    assert_eq!(
        rows(labels.category_mask("spoon")),
        ["......", "......", "......", "....##", "....##"]
    );
    assert!(labels.category_mask("fork").iter().all(|&v| v == 0));
    let boxes = labels.category_bboxes("cup");
    assert_eq!(
        boxes[0],
        PixelBox {
            x_min: 1,
            y_min: 0,
            x_max: 2,
            y_max: 3
        }
    );
    assert!(boxes[0].contains(1, 3) && !boxes[0].contains(0, 0) && !boxes[0].contains(3, 0));
}

/// A box stored with its corners in the other order is the same box: the reference takes min
/// and max per axis; fractional bounds keep the pixels inside the float box.
#[test]
fn boxes_with_reversed_corners_are_the_same_box() {
    let b = PixelBox::from_float([10.5, 8.0, 2.2, 1.0]);
    assert_eq!((b.x_min, b.y_min, b.x_max, b.y_max), (3, 1, 10, 8));
    assert_eq!(b, PixelBox::from_float([2.2, 1.0, 10.5, 8.0]));
    assert!(b.contains(3, 1) && b.contains(10, 8) && !b.contains(2, 1) && !b.contains(11, 8));
}

#[test]
fn a_one_point_polygon_names_file_category_and_count() {
    let text = LABEL.replace("[[4, 3], [5, 3], [5, 4], [4, 4]]", "[[4, 3]]");
    let error = read_lerf_labels(text.as_bytes(), "frame_00006.json").unwrap_err();
    assert_eq!(
        error.to_string(),
        "frame_00006.json: object 1 (\"spoon\"): expected a polygon of at least 3 points, got 1"
    );
}

#[test]
fn malformed_label_files_are_refused() {
    let cases = [
        (
            LABEL.replace("[4, 3], [5, 3]", "[4, 3, 1], [5, 3]"),
            "expected points [x, y]",
        ),
        (
            LABEL.replace("\"width\": 6", "\"width\": 0"),
            "expected a positive image size",
        ),
        (
            LABEL.replace("[4.0, 3.0, 5.0, 4.0]", "[4.0, 3.0]"),
            "expected a bbox of 4 finite numbers",
        ),
        (
            LABEL.replace("[5, 3], [5, 4]", "[5e9, 3], [5, 4]"),
            "expected coordinates within",
        ),
        (
            LABEL.replace("\"category\": \"spoon\", ", ""),
            "missing field `category`",
        ),
    ];
    for (text, expected) in cases {
        let error = read_lerf_labels(text.as_bytes(), "l.json").unwrap_err();
        assert!(error.problem.contains(expected), "{expected}: {error}");
    }
}

#[test]
fn real_lerf_ovs_labels_parse_and_fill() {
    let Some(dir) = data_dir() else { return };
    let mut num_files = 0;
    for scene in std::fs::read_dir(dir.join("lerf_ovs_labels")).unwrap() {
        for entry in std::fs::read_dir(scene.unwrap().path()).unwrap() {
            let path = entry.unwrap().path();
            let name = path.display().to_string();
            let labels = read_lerf_labels(&std::fs::read(&path).unwrap(), &name).unwrap();
            assert_eq!(
                format!("{}.json", labels.stem()),
                path.file_name().unwrap().to_str().unwrap()
            );
            for category in labels.categories() {
                let mask = labels.category_mask(category);
                assert_eq!(mask.len(), labels.width as usize * labels.height as usize);
                let pixels = mask.iter().filter(|&&v| v == 1).count();
                assert!(pixels > 0, "{name}: {category} is empty");
                // The stored boxes enclose their polygons, so nearly every mask pixel is in one.
                let boxes = labels.category_bboxes(category);
                let width = labels.width as usize;
                let outside = (0..mask.len())
                    .filter(|&i| {
                        mask[i] == 1
                            && !boxes
                                .iter()
                                .any(|b| b.contains((i % width) as i64, (i / width) as i64))
                    })
                    .count();
                assert!(
                    outside * 50 <= pixels,
                    "{name}: {category}: {outside} of {pixels} pixels outside the boxes"
                );
            }
            num_files += 1;
        }
    }
    assert_eq!(num_files, 22);
}

/// Writes the GT mask of every category of a label file and has `tests/python/fill_check.py`
/// fill the same file with `cv2.fillPoly`; panics on any pixel that differs. Returns the
/// number of masks compared.
fn assert_masks_equal_opencv(path: &std::path::Path) -> usize {
    let name = path.display().to_string();
    let labels = read_lerf_labels(&std::fs::read(path).unwrap(), &name).unwrap();
    let masks = tempfile::tempdir().unwrap();
    let shape = [labels.height as usize, labels.width as usize];
    for (index, category) in labels.categories().into_iter().enumerate() {
        let npy = write_npy_u8(&shape, &labels.category_mask(category)).unwrap();
        std::fs::write(masks.path().join(format!("{index}.npy")), npy).unwrap();
    }
    let output = std::process::Command::new("python3")
        .arg(python_script("fill_check.py"))
        .arg(path)
        .arg(masks.path())
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{name}: {}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    labels.categories().len()
}

/// Every GT mask of the 22 real LERF-OVS label files, pixel for pixel against OpenCV's
/// `fillPoly` (what LangSplat's evaluation fills them with).
#[test]
fn real_lerf_ovs_masks_equal_opencv_fill_poly() {
    let Some(dir) = data_dir() else { return };
    if !python_has("cv2, numpy") {
        return;
    }
    let mut num_checked = 0;
    for scene in std::fs::read_dir(dir.join("lerf_ovs_labels")).unwrap() {
        for entry in std::fs::read_dir(scene.unwrap().path()).unwrap() {
            num_checked += assert_masks_equal_opencv(&entry.unwrap().path());
        }
    }
    eprintln!("{num_checked} real GT masks equal OpenCV's fillPoly");
    assert!(num_checked > 100, "{num_checked}");
}

/// 400 random polygons (3 to 12 vertices in a 40 × 30 image, self-intersecting ones
/// included), pixel for pixel against OpenCV's `fillPoly`.
#[test]
fn random_polygons_fill_as_opencv_does() {
    if !python_has("cv2, numpy") {
        return;
    }
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let objects: Vec<serde_json::Value> = (0..400)
        .map(|index| {
            let polygon: Vec<[f64; 2]> = (0..rng.random_range(3..=12))
                .map(|_| {
                    [
                        f64::from(rng.random_range(0..40)) + rng.random_range(0.0..1.0),
                        f64::from(rng.random_range(0..30)) + rng.random_range(0.0..1.0),
                    ]
                })
                .collect();
            serde_json::json!({
                "category": format!("polygon {index}"),
                "segmentation": polygon,
                "bbox": [0.0, 0.0, 39.0, 29.0],
            })
        })
        .collect();
    let label = serde_json::json!({
        "info": {"name": "frame_00001.jpg", "width": 40, "height": 30},
        "objects": objects,
    });
    let folder = tempfile::tempdir().unwrap();
    let path = folder.path().join("frame_00001.json");
    std::fs::write(&path, serde_json::to_vec(&label).unwrap()).unwrap();
    assert_eq!(assert_masks_equal_opencv(&path), 400);
}

#[test]
fn fuzzed_label_files_never_panic() {
    fuzz(LABEL.as_bytes(), 300, 9, |b| {
        read_lerf_labels(b, "f.json").map(|l| l.category_mask("cup"))
    });
}

/// Found by trying it: a 10 MB category made the worker's failure message 10 MB, which the
/// coordinator refused (413), so the real cause was never recorded.
#[test]
fn a_huge_category_is_refused_with_a_short_message() {
    let huge = "x".repeat(10 << 20);
    let text = LABEL.replace("\"spoon\"", &format!("\"{huge}\""));
    let error = read_lerf_labels(text.as_bytes(), "frame_00006.json")
        .unwrap_err()
        .to_string();
    assert!(error.len() < 1_000, "{} bytes", error.len());
    assert!(
        error.contains("MAX_QUERY_CHARS") && error.contains("10485760"),
        "{error}"
    );
}

#[test]
fn label_files_and_polygons_past_the_limits_are_refused_before_parsing_them_all() {
    let big = vec![b' '; nrgs_schemas::limits::MAX_LABEL_FILE_BYTES + 1];
    let error = read_lerf_labels(&big, "frame_00006.json")
        .unwrap_err()
        .to_string();
    assert!(error.contains("MAX_LABEL_FILE_BYTES"), "{error}");
    let points = vec!["[1, 2]"; nrgs_schemas::limits::MAX_POLYGON_VERTICES + 1].join(", ");
    let text = LABEL.replace("[[4, 3], [5, 3], [5, 4], [4, 4]]", &format!("[{points}]"));
    let error = read_lerf_labels(text.as_bytes(), "frame_00006.json")
        .unwrap_err()
        .to_string();
    assert!(error.contains("MAX_POLYGON_VERTICES"), "{error}");
}
