//! Test-view ground truth as LERF-OVS label JSON (`label/<stem>.json`): per queried node
//! visible in the view, the rendered GT mask of its own granularity, one object per
//! 8-connected component (at least `min_label_fraction` of the image and 4 pixels) with its
//! traced outer contour as the polygon and its inclusive pixel box as the bbox. Holes of a
//! component are not cut out (the LERF format has one polygon per object); the filled
//! polygon covers the component exactly when it has none. Plus the previews.

use super::masks::{components, trace_contour};
use super::render::ViewTruth;
use super::scene::Node;
use crate::formats::FormatError;
use crate::formats::png_mask::write_png_rgb8;
use serde_json::json;

/// One annotated test view.
pub struct TestLabels {
    /// The label JSON bytes.
    pub json: Vec<u8>,
    /// Categories annotated, in file order.
    pub categories: Vec<String>,
    /// Per category (file order), the H × W union of its annotated components.
    pub masks: Vec<Vec<bool>>,
}

/// The labels of one test view named `stem`. `queries` are the queried node ids.
pub fn test_labels(
    stem: &str,
    truth: &ViewTruth,
    nodes: &[Node],
    queries: &[usize],
    min_label_fraction: f64,
) -> TestLabels {
    let (width, height) = (truth.width, truth.height);
    let min_pixels = ((min_label_fraction * (width * height) as f64).ceil() as usize).max(4);
    let mut objects = Vec::new();
    let mut categories = Vec::new();
    let mut masks = Vec::new();
    // Coarse categories first, like the real files (objects, then their parts).
    let mut ordered: Vec<usize> = queries.to_vec();
    ordered.sort_by_key(|&n| (std::cmp::Reverse(nodes[n].level), n));
    for node in ordered {
        let level = nodes[node].level as usize;
        let binary: Vec<i32> = truth.labels[level - 1]
            .iter()
            .map(|&l| if l == node as i32 { 1 } else { -1 })
            .collect();
        let (found, _) = components(&binary, width, height);
        let mut union = vec![false; width * height];
        let mut any = false;
        for component in found.iter().filter(|c| c.pixels.len() >= min_pixels) {
            any = true;
            let start = component.pixels.iter().copied().min().unwrap_or(0);
            let inside = |x: i64, y: i64| {
                x >= 0
                    && y >= 0
                    && (x as usize) < width
                    && (y as usize) < height
                    && binary[y as usize * width + x as usize] == 1
            };
            let mut polygon =
                trace_contour(inside, ((start % width) as i64, (start / width) as i64));
            while polygon.len() < 3 {
                polygon.push(polygon[polygon.len() - 1]);
            }
            let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
            for &pixel in &component.pixels {
                union[pixel] = true;
                let (x, y) = (pixel % width, pixel / width);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            }
            let segmentation: Vec<[f64; 2]> =
                polygon.iter().map(|p| [p[0] as f64, p[1] as f64]).collect();
            objects.push(json!({
                "category": nodes[node].name,
                "group": categories.len() + 1,
                "segmentation": segmentation,
                "area": component.pixels.len() as f64,
                "layer": nodes[node].level as f64,
                "bbox": [x0 as f64, y0 as f64, x1 as f64, y1 as f64],
                "iscrowd": 0,
                "note": "",
            }));
        }
        if any {
            categories.push(nodes[node].name.clone());
            masks.push(union);
        }
    }
    let file = json!({
        "info": {
            "name": format!("{stem}.png"),
            "width": width,
            "height": height,
            "depth": 3,
            "note": "synthetic ground truth (nrgs synth)",
        },
        "objects": objects,
    });
    let mut json = serde_json::to_vec(&file).expect("label json serializes");
    json.push(b'\n');
    TestLabels {
        json,
        categories,
        masks,
    }
}

fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// A distinct colour per category index (golden-angle hues).
fn category_colour(index: usize) -> [f32; 3] {
    let hue = (index as f32 * 0.618_034).fract() * 6.0;
    let x = 1.0 - (hue % 2.0 - 1.0).abs();
    let [r, g, b] = match hue as u32 {
        0 => [1.0, x, 0.0],
        1 => [x, 1.0, 0.0],
        2 => [0.0, 1.0, x],
        3 => [0.0, x, 1.0],
        4 => [x, 0.0, 1.0],
        _ => [1.0, 0.0, x],
    };
    [0.15 + 0.85 * r, 0.15 + 0.85 * g, 0.15 + 0.85 * b]
}

/// `previews/<stem>_rgb.png` and `previews/<stem>_labels.png`: the RGB render, and the GT
/// masks coloured per category over a darkened render (finer categories drawn on top).
pub fn previews(truth: &ViewTruth, labels: &TestLabels) -> Result<(Vec<u8>, Vec<u8>), FormatError> {
    let (width, height) = (truth.width as u32, truth.height as u32);
    let rgb: Vec<u8> = truth.rgb.iter().map(|&v| to_u8(v)).collect();
    let mut painted: Vec<f32> = truth.rgb.iter().map(|v| 0.35 * v).collect();
    for (index, mask) in labels.masks.iter().enumerate() {
        let colour = category_colour(index);
        for (pixel, _) in mask.iter().enumerate().filter(|(_, inside)| **inside) {
            for (k, c) in colour.iter().enumerate() {
                painted[pixel * 3 + k] = 0.25 * painted[pixel * 3 + k] + 0.75 * c;
            }
        }
    }
    let painted: Vec<u8> = painted.iter().map(|&v| to_u8(v)).collect();
    Ok((
        write_png_rgb8(width, height, &rgb)?,
        write_png_rgb8(width, height, &painted)?,
    ))
}
