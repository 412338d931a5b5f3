//! 2D mask tools: 8-connected components of a label map, Chebyshev dilation of a binary mask,
//! and Moore-neighbour contour tracing.

/// The 8 neighbours in clockwise order (image axes, y down) starting west.
const CLOCKWISE: [(i64, i64); 8] = [
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
];

/// One 8-connected component of equal labels.
#[derive(Debug, Clone, PartialEq)]
pub struct Component {
    pub label: i32,
    /// Pixel indices (row-major), in flood order.
    pub pixels: Vec<usize>,
}

/// The 8-connected components of equal non-negative labels, in raster order of their first
/// pixel, and the component index of every pixel (`usize::MAX` for label −1).
pub fn components(labels: &[i32], width: usize, height: usize) -> (Vec<Component>, Vec<usize>) {
    let mut index = vec![usize::MAX; labels.len()];
    let mut found = Vec::new();
    let mut stack = Vec::new();
    for start in 0..labels.len() {
        if labels[start] < 0 || index[start] != usize::MAX {
            continue;
        }
        let label = labels[start];
        let id = found.len();
        let mut pixels = Vec::new();
        index[start] = id;
        stack.push(start);
        while let Some(pixel) = stack.pop() {
            pixels.push(pixel);
            let (x, y) = ((pixel % width) as i64, (pixel / width) as i64);
            for (dx, dy) in CLOCKWISE {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= width as i64 || ny >= height as i64 {
                    continue;
                }
                let neighbour = ny as usize * width + nx as usize;
                if labels[neighbour] == label && index[neighbour] == usize::MAX {
                    index[neighbour] = id;
                    stack.push(neighbour);
                }
            }
        }
        found.push(Component { label, pixels });
    }
    (found, index)
}

/// The pixels within Chebyshev distance `radius` of a set pixel of `mask` (a separable max
/// filter), `width × height` row-major.
pub fn dilate(mask: &[bool], width: usize, height: usize, radius: usize) -> Vec<bool> {
    if radius == 0 {
        return mask.to_vec();
    }
    let mut rows = vec![false; mask.len()];
    for y in 0..height {
        let row = &mask[y * width..(y + 1) * width];
        // Running count of set pixels in the window [x − r, x + r].
        let mut count = row[..radius.min(width)].iter().filter(|&&v| v).count();
        for x in 0..width {
            if x + radius < width && row[x + radius] {
                count += 1;
            }
            if x > radius && row[x - radius - 1] {
                count -= 1;
            }
            rows[y * width + x] = count > 0;
        }
    }
    let mut out = vec![false; mask.len()];
    for x in 0..width {
        let mut count = (0..radius.min(height))
            .filter(|&y| rows[y * width + x])
            .count();
        for y in 0..height {
            if y + radius < height && rows[(y + radius) * width + x] {
                count += 1;
            }
            if y > radius && rows[(y - radius - 1) * width + x] {
                count -= 1;
            }
            out[y * width + x] = count > 0;
        }
    }
    out
}

/// The outer contour of the 8-connected component containing `start`, the component's first
/// pixel in raster order, as pixel coordinates (x, y) in clockwise order (Moore-neighbour
/// tracing, stopped when the first move repeats). Consecutive points are 8-neighbours, so the
/// polygon's Bresenham edges are exactly the boundary pixels; collinear runs are merged.
pub fn trace_contour(inside: impl Fn(i64, i64) -> bool, start: (i64, i64)) -> Vec<[i64; 2]> {
    let mut contour = vec![[start.0, start.1]];
    // The west neighbour of the first pixel in raster order is outside.
    let mut current = start;
    let mut backtrack = 0usize; // direction index of the last outside neighbour
    let mut first_move: Option<(i64, i64)> = None;
    let limit = 1 << 26;
    for _ in 0..limit {
        let mut next = None;
        for step in 1..=8 {
            let direction = (backtrack + step) % 8;
            let (dx, dy) = CLOCKWISE[direction];
            let candidate = (current.0 + dx, current.1 + dy);
            if inside(candidate.0, candidate.1) {
                next = Some((candidate, direction));
                break;
            }
        }
        let Some((pixel, direction)) = next else {
            break; // a single pixel
        };
        if current == start {
            match first_move {
                None => first_move = Some(pixel),
                Some(first) if first == pixel => break,
                Some(_) => {}
            }
        }
        // The neighbour scanned just before `pixel` is outside; the next scan starts after it,
        // seen from `pixel`.
        let (bx, by) = CLOCKWISE[(direction + 7) % 8];
        let outside = (current.0 + bx - pixel.0, current.1 + by - pixel.1);
        backtrack = CLOCKWISE
            .iter()
            .position(|&d| d == outside)
            .unwrap_or((direction + 4) % 8);
        current = pixel;
        contour.push([pixel.0, pixel.1]);
    }
    if contour.len() > 1 && contour.last() == contour.first() {
        contour.pop();
    }
    simplify(contour)
}

/// Drops points in the middle of straight runs of equal steps (Bresenham redraws them).
fn simplify(points: Vec<[i64; 2]>) -> Vec<[i64; 2]> {
    if points.len() < 4 {
        return points;
    }
    let n = points.len();
    let step = |a: [i64; 2], b: [i64; 2]| (b[0] - a[0], b[1] - a[1]);
    (0..n)
        .filter(|&i| {
            let (previous, here, next) = (points[(i + n - 1) % n], points[i], points[(i + 1) % n]);
            step(previous, here) != step(here, next)
        })
        .map(|i| points[i])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formats::lerf_labels::fill_polygon;

    fn grid(rows: &[&str]) -> (Vec<i32>, usize, usize) {
        let width = rows[0].len();
        let labels = rows
            .iter()
            .flat_map(|r| r.bytes().map(|b| if b == b'#' { 1 } else { -1 }))
            .collect();
        (labels, width, rows.len())
    }

    fn refill(rows: &[&str]) -> Vec<u8> {
        let (labels, width, height) = grid(rows);
        let (found, _) = components(&labels, width, height);
        let mut mask = vec![0u8; width * height];
        for component in found {
            let start = component.pixels[0];
            let inside = |x: i64, y: i64| {
                x >= 0
                    && y >= 0
                    && (x as usize) < width
                    && (y as usize) < height
                    && labels[y as usize * width + x as usize] == 1
            };
            let polygon = trace_contour(inside, ((start % width) as i64, (start / width) as i64));
            fill_polygon(&mut mask, width, height, &polygon);
        }
        mask
    }

    #[test]
    fn traced_polygons_fill_back_to_the_shape() {
        let shapes: [&[&str]; 4] = [
            &["......", ".####.", ".####.", "..##..", "......"],
            &["#.....", ".#....", "..#..#", "...##.", "......"],
            &[".#.#.", "#####", ".#.#.", "##.##"],
            &["###", "#.#", "#.#", "#.#"],
        ];
        for rows in shapes {
            let (labels, _, _) = grid(rows);
            let expected: Vec<u8> = labels.iter().map(|&l| u8::from(l == 1)).collect();
            assert_eq!(refill(rows), expected, "{rows:?}");
        }
    }

    #[test]
    fn components_are_8_connected_and_dilation_is_chebyshev() {
        let (labels, width, height) = grid(&["#..#", ".#..", "...#"]);
        let (found, _) = components(&labels, width, height);
        assert_eq!(found.len(), 3);
        let mut mask = vec![false; 25];
        mask[12] = true;
        let grown = dilate(&mask, 5, 5, 1);
        assert_eq!(grown.iter().filter(|&&v| v).count(), 9);
        assert!(grown[6] && grown[18] && !grown[0]);
        assert_eq!(dilate(&mask, 5, 5, 2).iter().filter(|&&v| v).count(), 25);
    }
}
