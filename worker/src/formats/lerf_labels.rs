//! LERF-OVS label files (`frame_XXXXX.json`, released with LangSplat): image size and, per
//! object, a category, a polygon and a box. Masks are filled as PROTOCOL.md §6 says.

use super::FormatError;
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
/// From a stored float box [x1, y1, x2, y2], `x_min = ceil(x1)`, `x_max = floor(x2)` (and
/// likewise for y), so that integer pixel (x, y) lies inside exactly when
/// `x1 ≤ x ≤ x2 && y1 ≤ y ≤ y2`, the reference's comparison with the float box.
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
            x_min: x1.ceil() as i64,
            y_min: y1.ceil() as i64,
            x_max: x2.floor() as i64,
            y_max: y2.floor() as i64,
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
    let mut objects = Vec::with_capacity(raw.objects.len());
    for (index, object) in raw.objects.into_iter().enumerate() {
        let error = |problem: String| {
            FormatError::new(
                file,
                format!("object {index} ('{}'): {problem}", object.category),
            )
        };
        if object.segmentation.len() < 3 {
            return Err(error(format!(
                "expected a polygon of at least 3 points, got {}",
                object.segmentation.len()
            )));
        }
        let mut polygon = Vec::with_capacity(object.segmentation.len());
        for point in &object.segmentation {
            let &[x, y] = point.as_slice() else {
                return Err(error(format!("expected points [x, y], got {point:?}")));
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
                    "expected a bbox of 4 finite numbers, got {:?}",
                    object.bbox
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

/// Sets to 1 the pixels of a polygon, like OpenCV `fillPoly` (PROTOCOL.md §6): every integer
/// point (x, y) inside by the even-odd rule, plus the closed polygon's 8-connected edges
/// (Bresenham lines from each vertex to the next, the last back to the first), clipped to
/// the `width × height` row-major mask. Crossings are computed exactly in integers.
pub fn fill_polygon(mask: &mut [u8], width: usize, height: usize, polygon: &[[i64; 2]]) {
    if width == 0 || height == 0 || mask.len() < width * height || polygon.is_empty() {
        return;
    }
    let (w, h) = (width as i64, height as i64);
    let mut set = |x: i64, y: i64| {
        if (0..w).contains(&x) && (0..h).contains(&y) {
            mask[(y * w + x) as usize] = 1;
        }
    };
    let edges = || polygon.iter().zip(polygon.iter().cycle().skip(1));
    let y_low = polygon.iter().map(|p| p[1]).min().unwrap_or(0).max(0);
    let y_high = polygon.iter().map(|p| p[1]).max().unwrap_or(-1).min(h - 1);
    let mut crossings: Vec<i64> = Vec::new();
    for y in y_low..=y_high {
        // Point (x, y) is inside iff an odd number of crossings c satisfy c ≤ x; with the
        // crossings sorted that is c[2k] ≤ x < c[2k+1], i.e. ceil(c[2k]) ≤ x < ceil(c[2k+1]).
        crossings.clear();
        for (&[x0, y0], &[x1, y1]) in edges() {
            if (y0 <= y) != (y1 <= y) {
                let (mut numerator, mut denominator) = ((y - y0) * (x1 - x0), y1 - y0);
                if denominator < 0 {
                    (numerator, denominator) = (-numerator, -denominator);
                }
                crossings.push(x0 - (-numerator).div_euclid(denominator));
            }
        }
        crossings.sort_unstable();
        for pair in crossings.chunks_exact(2) {
            if let &[start, end] = pair {
                for x in start.max(0)..end.min(w) {
                    set(x, y);
                }
            }
        }
    }
    for (&[x0, y0], &[x1, y1]) in edges() {
        bresenham([x0, y0], [x1, y1], &mut set);
    }
}

/// The 8-connected line from `a` to `b`, both ends included (Zingl's integer Bresenham).
fn bresenham(a: [i64; 2], b: [i64; 2], plot: &mut impl FnMut(i64, i64)) {
    let ([mut x, mut y], [x1, y1]) = (a, b);
    let (dx, dy) = ((x1 - x).abs(), -(y1 - y).abs());
    let (sx, sy) = ((x1 - x).signum(), (y1 - y).signum());
    let mut error = dx + dy;
    loop {
        plot(x, y);
        if x == x1 && y == y1 {
            break;
        }
        let doubled = 2 * error;
        if doubled >= dy {
            error += dy;
            x += sx;
        }
        if doubled <= dx {
            error += dx;
            y += sy;
        }
    }
}

#[cfg(test)]
#[path = "lerf_labels_tests.rs"]
mod tests;
