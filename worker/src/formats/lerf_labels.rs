//! LERF-OVS label files (`frame_XXXXX.json`, released with LangSplat): image size and, per
//! object, a category, a polygon and a box. Masks are filled as docs/protocol.md §7 says.

use super::FormatError;
use nrgs_schemas::limits::{
    MAX_LABEL_FILE_BYTES, MAX_LABEL_OBJECTS, MAX_POLYGON_VERTICES, MAX_QUERY_CHARS, quote,
};
use serde::Deserialize;

/// The largest |coordinate| a polygon vertex may have (the images are about 1000 px).
pub const MAX_COORDINATE: f64 = 1_048_576.0;
/// The largest label image, in pixels, for which masks are built.
pub const MAX_PIXELS: u64 = 1 << 28;

#[derive(Deserialize)]
struct RawFile {
    info: RawInfo,
    objects: Vec<RawObject>,
}

#[derive(Deserialize)]
struct RawInfo {
    name: String,
    width: u32,
    height: u32,
}

#[derive(Deserialize)]
struct RawObject {
    category: String,
    segmentation: Vec<Vec<f64>>,
    bbox: Vec<f64>,
}

/// One annotated object.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelObject {
    /// The open-vocabulary query, e.g. `chopsticks`.
    pub category: String,
    /// Polygon vertices (x, y), truncated toward zero to integers as `np.int32` does.
    pub polygon: Vec<[i64; 2]>,
    /// The box as stored: x1, y1, x2, y2 in pixels.
    pub bbox: [f64; 4],
}

/// A box in integer pixel coordinates with inclusive bounds; empty when min > max.
///
/// From a stored float box [x1, y1, x2, y2], with corners in either order as the reference
/// takes min and max per axis: `x_min = ceil(min(x1, x2))`, `x_max = floor(max(x1, x2))` (and
/// likewise for y), so that integer pixel (x, y) lies inside exactly when
/// `min(x1, x2) ≤ x ≤ max(x1, x2)` (and likewise for y), the reference's comparison with the
/// float box.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelBox {
    /// Smallest column inside.
    pub x_min: i64,
    /// Smallest row inside.
    pub y_min: i64,
    /// Largest column inside.
    pub x_max: i64,
    /// Largest row inside.
    pub y_max: i64,
}

impl PixelBox {
    /// The integer box of a float box, as described on the type.
    pub fn from_float(bbox: [f64; 4]) -> Self {
        let [x1, y1, x2, y2] = bbox;
        PixelBox {
            x_min: x1.min(x2).ceil() as i64,
            y_min: y1.min(y2).ceil() as i64,
            x_max: x1.max(x2).floor() as i64,
            y_max: y1.max(y2).floor() as i64,
        }
    }

    /// Whether pixel (column `x`, row `y`) lies inside (bounds inclusive).
    pub fn contains(&self, x: i64, y: i64) -> bool {
        (self.x_min..=self.x_max).contains(&x) && (self.y_min..=self.y_max).contains(&y)
    }
}

/// One label file.
#[derive(Debug, Clone, PartialEq)]
pub struct LerfLabels {
    /// Path or store key of the file.
    pub file: String,
    /// `info.name`, the image file name, e.g. `frame_00006.jpg`.
    pub image_name: String,
    /// Label image width in pixels.
    pub width: u32,
    /// Label image height in pixels.
    pub height: u32,
    /// The objects in file order.
    pub objects: Vec<LabelObject>,
}

/// Reads a label file. Extra fields are ignored. Refused: a JSON error, a zero or huge size,
/// a point that is not [x, y], a coordinate beyond ±[`MAX_COORDINATE`] or not finite, a
/// box that is not 4 numbers, and a polygon of fewer than 3 points (one or two points
/// enclose nothing; the reference would draw them as a dot or a line, we refuse them).
pub fn read_lerf_labels(bytes: &[u8], file: &str) -> Result<LerfLabels, FormatError> {
    if bytes.len() > MAX_LABEL_FILE_BYTES {
        return Err(FormatError::new(
            file,
            format!(
                "{} bytes, more than a label file may have ({MAX_LABEL_FILE_BYTES}, \
                 MAX_LABEL_FILE_BYTES)",
                bytes.len()
            ),
        ));
    }
    let raw: RawFile = serde_json::from_slice(bytes).map_err(|error| {
        let message = error.to_string();
        let message = message
            .split(" at line ")
            .next()
            .unwrap_or(&message)
            .to_string();
        FormatError::new(
            file,
            format!(
                "invalid lerf label json at line {}, column {}: {message}",
                error.line(),
                error.column()
            ),
        )
    })?;
    let (width, height) = (raw.info.width, raw.info.height);
    if width == 0 || height == 0 || u64::from(width) * u64::from(height) > MAX_PIXELS {
        return Err(FormatError::new(
            file,
            format!("expected a positive image size of at most 2^28 pixels, got {width}×{height}"),
        ));
    }
    if raw.objects.len() > MAX_LABEL_OBJECTS {
        return Err(FormatError::new(
            file,
            format!(
                "{} objects, more than a label file may have ({MAX_LABEL_OBJECTS}, \
                 MAX_LABEL_OBJECTS)",
                raw.objects.len()
            ),
        ));
    }
    let mut objects = Vec::with_capacity(raw.objects.len());
    for (index, object) in raw.objects.into_iter().enumerate() {
        let error = |problem: String| {
            FormatError::new(
                file,
                format!("object {index} ({}): {problem}", quote(&object.category)),
            )
        };
        let category_chars = object.category.chars().count();
        if category_chars == 0 || category_chars > MAX_QUERY_CHARS {
            return Err(error(format!(
                "expected a category of 1 to {MAX_QUERY_CHARS} characters (MAX_QUERY_CHARS), \
                 got {category_chars}"
            )));
        }
        if object.segmentation.len() > MAX_POLYGON_VERTICES {
            return Err(error(format!(
                "a polygon of {} points, more than {MAX_POLYGON_VERTICES} \
                 (MAX_POLYGON_VERTICES)",
                object.segmentation.len()
            )));
        }
        if object.segmentation.len() < 3 {
            return Err(error(format!(
                "expected a polygon of at least 3 points, got {}",
                object.segmentation.len()
            )));
        }
        let mut polygon = Vec::with_capacity(object.segmentation.len());
        for point in &object.segmentation {
            let &[x, y] = point.as_slice() else {
                return Err(error(format!(
                    "expected points [x, y], got {}",
                    quote(&format!("{point:?}"))
                )));
            };
            if !(x.abs() <= MAX_COORDINATE && y.abs() <= MAX_COORDINATE) {
                return Err(error(format!(
                    "expected coordinates within ±{MAX_COORDINATE}, got [{x}, {y}]"
                )));
            }
            polygon.push([x.trunc() as i64, y.trunc() as i64]);
        }
        let bbox: [f64; 4] = object
            .bbox
            .as_slice()
            .try_into()
            .ok()
            .filter(|b: &[f64; 4]| b.iter().all(|v| v.is_finite()))
            .ok_or_else(|| {
                error(format!(
                    "expected a bbox of 4 finite numbers, got {}",
                    quote(&format!("{:?}", object.bbox))
                ))
            })?;
        objects.push(LabelObject {
            category: object.category,
            polygon,
            bbox,
        });
    }
    Ok(LerfLabels {
        file: file.into(),
        image_name: raw.info.name,
        width,
        height,
        objects,
    })
}

impl LerfLabels {
    /// The image stem, e.g. `frame_00006` for `frame_00006.jpg`.
    pub fn stem(&self) -> &str {
        self.image_name
            .rsplit_once('.')
            .map_or(&self.image_name, |(stem, _)| stem)
    }

    /// The distinct categories in order of first appearance.
    pub fn categories(&self) -> Vec<&str> {
        let mut categories: Vec<&str> = Vec::new();
        for object in &self.objects {
            if !categories.contains(&object.category.as_str()) {
                categories.push(&object.category);
            }
        }
        categories
    }

    /// The GT mask of a category, `height × width` row-major of 0/1: the OR of its
    /// polygons, each filled by [`fill_polygon`]. All zeros for an unknown category.
    pub fn category_mask(&self, category: &str) -> Vec<u8> {
        let (width, height) = (self.width as usize, self.height as usize);
        let mut mask = vec![0u8; width * height];
        for object in self.objects.iter().filter(|o| o.category == category) {
            fill_polygon(&mut mask, width, height, &object.polygon);
        }
        mask
    }

    /// The boxes of a category's objects as integer pixel boxes (see [`PixelBox`]).
    pub fn category_bboxes(&self, category: &str) -> Vec<PixelBox> {
        self.objects
            .iter()
            .filter(|o| o.category == category)
            .map(|o| PixelBox::from_float(o.bbox))
            .collect()
    }
}

/// Fractional bits of the fixed-point x of OpenCV's polygon filler.
const XY_SHIFT: u32 = 16;

/// Sets to 1 the pixels of a polygon as OpenCV's `fillPoly` (8-connected, no shift) does since
/// 4.11, the filler of LangSplat's evaluation (docs/protocol.md §7), pixel for pixel wherever the
/// vertices lie in the image. Its rules:
/// - every edge of the closed polygon (the last vertex back to the first) is drawn as
///   OpenCV's 8-connected line (`draw_line`);
/// - an edge from (x0, y0) to (x1, y1), y0 < y1, is active on rows y0 ≤ y < y1; its x is kept
///   in 16-bit fixed point, starting at x0 + ½ and stepping by (x1 − x0) / (y1 − y0) rounded
///   down (an edge with an end outside the image starts from its clipped ends);
/// - on each row the active x's, sorted, pair up, and each pair (a, b) fills
///   floor(a) ..= ceil(b) − 1, clipped to the image: the pixels whose centre-shifted x lies in
///   [a, b).
///
/// OpenCV ≤ 4.10 (LangSplat's own runs) filled floor(a) ..= floor(b) with the step truncated
/// toward zero: on the 22 real LERF-OVS label files that is 0.03 % of a mask's pixels more.
/// `tests/python/fill_check.py` compares this with `cv2.fillPoly` on those files; on random
/// polygons with vertices outside the image about one in ten still differs by a pixel.
pub fn fill_polygon(mask: &mut [u8], width: usize, height: usize, polygon: &[[i64; 2]]) {
    if width == 0 || height == 0 || mask.len() < width * height || polygon.is_empty() {
        return;
    }
    let (w, h) = (width as i64, height as i64);
    let half = 1i64 << (XY_SHIFT - 1);
    // (y0, y1, x at row y0, dx), all x in fixed point.
    let mut edges: Vec<(i64, i64, i64, i64)> = Vec::with_capacity(polygon.len());
    let mut previous = polygon[polygon.len() - 1];
    for &point in polygon {
        let (p0, p1) = (previous, point);
        previous = point;
        draw_line(mask, w, h, p0, p1);
        if p0[1] == p1[1] {
            continue;
        }
        let (mut e0, mut e1) = (p0, p1);
        if outside(p0, w, h) || outside(p1, w, h) {
            let (mut t0, mut t1) = (p0, p1);
            clip_line(w, h, &mut t0, &mut t1);
            if t0[1] != t1[1] {
                (e0, e1) = (t0, t1);
            }
        }
        let c0 = [(e0[0] << XY_SHIFT) + half, e0[1]];
        let c1 = [(e1[0] << XY_SHIFT) + half, e1[1]];
        let dx = floor_div(c1[0] - c0[0], c1[1] - c0[1]);
        let (y0, y1, from) = if p0[1] < p1[1] {
            (p0[1], p1[1], c0)
        } else {
            (p1[1], p0[1], c1)
        };
        edges.push((y0, y1, from[0] + (y0 - from[1]) * dx, dx));
    }
    if edges.len() < 2 {
        return;
    }
    let y_low = edges.iter().map(|e| e.0).min().unwrap_or(0).max(0);
    let y_high = edges.iter().map(|e| e.1).max().unwrap_or(0).min(h);
    let mut xs: Vec<i64> = Vec::new();
    for y in y_low..y_high {
        xs.clear();
        xs.extend(
            edges
                .iter()
                .filter(|e| e.0 <= y && y < e.1)
                .map(|e| e.2 + (y - e.0) * e.3),
        );
        xs.sort_unstable();
        for pair in xs.chunks_exact(2) {
            let (x1, x2) = (pair[0] >> XY_SHIFT, (pair[1] - 1) >> XY_SHIFT);
            if x1 < w && x2 >= 0 {
                let row = (y * w) as usize;
                mask[row + x1.max(0) as usize..=row + x2.min(w - 1) as usize].fill(1);
            }
        }
    }
}

/// a / b rounded toward −∞.
fn floor_div(a: i64, b: i64) -> i64 {
    let quotient = a / b;
    if a % b != 0 && (a < 0) != (b < 0) {
        quotient - 1
    } else {
        quotient
    }
}

fn outside(p: [i64; 2], w: i64, h: i64) -> bool {
    !(0..w).contains(&p[0]) || !(0..h).contains(&p[1])
}

/// OpenCV's `clipLine`: clips the segment to the `w × h` image in place (Cohen–Sutherland,
/// intersections truncated toward zero); false when it misses the image. Like OpenCV, the
/// ends may be moved even then.
fn clip_line(w: i64, h: i64, a: &mut [i64; 2], b: &mut [i64; 2]) -> bool {
    let (right, bottom) = (w - 1, h - 1);
    let code = |p: &[i64; 2]| {
        i32::from(p[0] < 0)
            + i32::from(p[0] > right) * 2
            + i32::from(p[1] < 0) * 4
            + i32::from(p[1] > bottom) * 8
    };
    let (mut c1, mut c2) = (code(a), code(b));
    let along = |from: i64, to: i64, d_other: i64, d_axis: i64| {
        (((to - from) as f64) * d_other as f64 / d_axis as f64) as i64
    };
    if c1 & c2 == 0 && c1 | c2 != 0 {
        if c1 & 12 != 0 {
            let y = if c1 < 8 { 0 } else { bottom };
            a[0] += along(a[1], y, b[0] - a[0], b[1] - a[1]);
            a[1] = y;
            c1 = i32::from(a[0] < 0) + i32::from(a[0] > right) * 2;
        }
        if c2 & 12 != 0 {
            let y = if c2 < 8 { 0 } else { bottom };
            b[0] += along(b[1], y, b[0] - a[0], b[1] - a[1]);
            b[1] = y;
            c2 = i32::from(b[0] < 0) + i32::from(b[0] > right) * 2;
        }
        if c1 & c2 == 0 && c1 | c2 != 0 {
            if c1 != 0 {
                let x = if c1 == 1 { 0 } else { right };
                a[1] += along(a[0], x, b[1] - a[1], b[0] - a[0]);
                a[0] = x;
                c1 = 0;
            }
            if c2 != 0 {
                let x = if c2 == 1 { 0 } else { right };
                b[1] += along(b[0], x, b[1] - a[1], b[0] - a[0]);
                b[0] = x;
                c2 = 0;
            }
        }
    }
    c1 | c2 == 0
}

/// OpenCV's 8-connected `LineIterator` (left to right), both ends included, clipped first:
/// the major axis steps every pixel, the minor one when the error, starting at
/// major − 2·minor, is negative before the step.
fn draw_line(mask: &mut [u8], w: i64, h: i64, a: [i64; 2], b: [i64; 2]) {
    let (mut p1, mut p2) = (a, b);
    if (outside(p1, w, h) || outside(p2, w, h)) && !clip_line(w, h, &mut p1, &mut p2) {
        return;
    }
    let (mut dx, mut dy) = (p2[0] - p1[0], p2[1] - p1[1]);
    if dx < 0 {
        (dx, dy) = (-dx, -dy);
        std::mem::swap(&mut p1, &mut p2);
    }
    let y_step = if dy < 0 { -1 } else { 1 };
    let dy = dy.abs();
    let vertical = dy > dx;
    let (major, minor) = if vertical { (dy, dx) } else { (dx, dy) };
    let mut error = major - 2 * minor;
    let [mut x, mut y] = p1;
    for _ in 0..=major {
        mask[(y * w + x) as usize] = 1;
        let minor_step = error < 0;
        error += -2 * minor + if minor_step { 2 * major } else { 0 };
        if vertical {
            y += y_step;
            x += i64::from(minor_step);
        } else {
            x += 1;
            if minor_step {
                y += y_step;
            }
        }
    }
}

#[cfg(test)]
#[path = "lerf_labels_tests.rs"]
mod tests;
