//! Surface sampling and the small 3D algebra of the scene model: points and normals on the
//! template shapes, surface frames, rotations as (w, x, y, z) quaternions.

use super::random::normal;
use super::templates::Shape;
use rand::Rng;
use std::f64::consts::{PI, TAU};

/// Column-major 3×3 rotation: `columns[k]` is the image of the k-th axis.
pub type Frame = [[f64; 3]; 3];

pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn unit(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 { a.map(|v| v / n) } else { a }
}

/// Surface area of a shape (Thomsen's approximation for ellipsoids, error < 1.1%).
pub fn area(shape: &Shape) -> f64 {
    match *shape {
        Shape::Cylinder {
            radius,
            z0,
            z1,
            bottom,
            top,
            ..
        } => {
            let caps = f64::from(u8::from(bottom) + u8::from(top));
            TAU * radius * (z1 - z0) + caps * PI * radius * radius
        }
        Shape::Cuboid { half, faces, .. } => (0..6)
            .filter(|face| faces & (1 << face) != 0)
            .map(|face| face_area(half, face))
            .sum(),
        Shape::Ellipsoid { radii, half, .. } => {
            let [a, b, c] = radii;
            let p = 1.6075;
            let mean = ((a * b).powf(p) + (a * c).powf(p) + (b * c).powf(p)) / 3.0;
            let full = 4.0 * PI * mean.powf(1.0 / p);
            if half == 0 { full } else { full / 2.0 }
        }
    }
}

/// Area of face `face` (0..6 = −x, +x, −y, +y, −z, +z) of a box with half extents `half`.
fn face_area(half: [f64; 3], face: u32) -> f64 {
    let axis = (face / 2) as usize;
    4.0 * half[(axis + 1) % 3] * half[(axis + 2) % 3]
}

/// A point on the shape, uniform in area, with its outward normal.
pub fn sample(shape: &Shape, rng: &mut impl Rng) -> ([f64; 3], [f64; 3]) {
    match *shape {
        Shape::Cylinder {
            centre,
            radius,
            z0,
            z1,
            bottom,
            top,
        } => {
            let side = TAU * radius * (z1 - z0);
            let cap = PI * radius * radius;
            let total = side + cap * f64::from(u8::from(bottom) + u8::from(top));
            let pick = rng.random_range(0.0..total);
            if pick < side {
                let angle = rng.random_range(0.0..TAU);
                let (s, c) = angle.sin_cos();
                let z = rng.random_range(z0..z1);
                (
                    [centre[0] + radius * c, centre[1] + radius * s, z],
                    [c, s, 0.0],
                )
            } else {
                let is_top = top && (!bottom || pick >= side + cap);
                let r = radius * rng.random::<f64>().sqrt();
                let (s, c) = rng.random_range(0.0..TAU).sin_cos();
                let (z, nz) = if is_top { (z1, 1.0) } else { (z0, -1.0) };
                ([centre[0] + r * c, centre[1] + r * s, z], [0.0, 0.0, nz])
            }
        }
        Shape::Cuboid {
            centre,
            half,
            faces,
        } => {
            let chosen: Vec<u32> = (0..6).filter(|f| faces & (1 << f) != 0).collect();
            let total: f64 = chosen.iter().map(|&f| face_area(half, f)).sum();
            let mut pick = rng.random_range(0.0..total);
            let mut face = chosen[chosen.len() - 1];
            for &f in &chosen {
                if pick < face_area(half, f) {
                    face = f;
                    break;
                }
                pick -= face_area(half, f);
            }
            let axis = (face / 2) as usize;
            let sign = if face.is_multiple_of(2) { -1.0 } else { 1.0 };
            let mut point = [0.0; 3];
            let mut normal_vector = [0.0; 3];
            for k in 0..3 {
                point[k] = if k == axis {
                    centre[k] + sign * half[k]
                } else {
                    centre[k] + rng.random_range(-half[k]..half[k])
                };
            }
            normal_vector[axis] = sign;
            (point, normal_vector)
        }
        Shape::Ellipsoid {
            centre,
            radii,
            half,
        } => {
            let [a, b, c] = radii;
            // Uniform directions mapped to the surface, thinned by the area element so that
            // the density is uniform in area.
            let bound = (b * c).max(a * c).max(a * b);
            loop {
                let d = unit([normal(rng), normal(rng), normal(rng)]);
                if (half < 0 && d[2] > 0.0) || (half > 0 && d[2] < 0.0) {
                    continue;
                }
                let element =
                    ((b * c * d[0]).powi(2) + (a * c * d[1]).powi(2) + (a * b * d[2]).powi(2))
                        .sqrt();
                if rng.random::<f64>() * bound <= element {
                    let point = [
                        centre[0] + a * d[0],
                        centre[1] + b * d[1],
                        centre[2] + c * d[2],
                    ];
                    return (point, unit([d[0] / a, d[1] / b, d[2] / c]));
                }
            }
        }
    }
}

/// A right-handed frame whose third column is `normal`, turned by `angle` about it.
pub fn surface_frame(normal_vector: [f64; 3], angle: f64) -> Frame {
    let n = unit(normal_vector);
    let helper = if n[2].abs() < 0.9 {
        [0.0, 0.0, 1.0]
    } else {
        [1.0, 0.0, 0.0]
    };
    let t1 = unit(cross(helper, n));
    let t2 = cross(n, t1);
    let (s, c) = angle.sin_cos();
    let u = [0, 1, 2].map(|k| c * t1[k] + s * t2[k]);
    let v = [0, 1, 2].map(|k| -s * t1[k] + c * t2[k]);
    [u, v, n]
}

/// The rotation of `angle` radians about the unit `axis` (Rodrigues), as a frame.
pub fn axis_angle(axis: [f64; 3], angle: f64) -> Frame {
    let [x, y, z] = unit(axis);
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    // Columns of the rotation matrix.
    [
        [t * x * x + c, t * x * y + s * z, t * x * z - s * y],
        [t * x * y - s * z, t * y * y + c, t * y * z + s * x],
        [t * x * z + s * y, t * y * z - s * x, t * z * z + c],
    ]
}

/// `a ∘ b` for column-major frames.
pub fn compose(a: &Frame, b: &Frame) -> Frame {
    b.map(|column| apply(a, column))
}

/// `frame · v`.
pub fn apply(frame: &Frame, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|k| frame[0][k] * v[0] + frame[1][k] * v[1] + frame[2][k] * v[2])
}

/// The unit quaternion (w, x, y, z) of a rotation frame (Shepperd's method).
pub fn quaternion(frame: &Frame) -> [f64; 4] {
    // m[r][c] in row-major terms: frame[c][r].
    let m = |r: usize, c: usize| frame[c][r];
    let trace = m(0, 0) + m(1, 1) + m(2, 2);
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (m(2, 1) - m(1, 2)) / s,
            (m(0, 2) - m(2, 0)) / s,
            (m(1, 0) - m(0, 1)) / s,
        ]
    } else if m(0, 0) > m(1, 1) && m(0, 0) > m(2, 2) {
        let s = (1.0 + m(0, 0) - m(1, 1) - m(2, 2)).sqrt() * 2.0;
        [
            (m(2, 1) - m(1, 2)) / s,
            0.25 * s,
            (m(0, 1) + m(1, 0)) / s,
            (m(0, 2) + m(2, 0)) / s,
        ]
    } else if m(1, 1) > m(2, 2) {
        let s = (1.0 + m(1, 1) - m(0, 0) - m(2, 2)).sqrt() * 2.0;
        [
            (m(0, 2) - m(2, 0)) / s,
            (m(0, 1) + m(1, 0)) / s,
            0.25 * s,
            (m(1, 2) + m(2, 1)) / s,
        ]
    } else {
        let s = (1.0 + m(2, 2) - m(0, 0) - m(1, 1)).sqrt() * 2.0;
        [
            (m(1, 0) - m(0, 1)) / s,
            (m(0, 2) + m(2, 0)) / s,
            (m(1, 2) + m(2, 1)) / s,
            0.25 * s,
        ]
    };
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let q = q.map(|v| v / norm);
    if q[0] < 0.0 { q.map(|v| -v) } else { q }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stages::synth::random::stream;

    #[test]
    fn quaternion_reproduces_the_frame() {
        let frame = compose(
            &axis_angle([0.3, -0.5, 0.8], 1.1),
            &surface_frame([0.1, 0.9, -0.2], 0.7),
        );
        let q = quaternion(&frame);
        let rotation = crate::formats::colmap::quaternion_to_rotation(q).unwrap();
        for r in 0..3 {
            for c in 0..3 {
                assert!((rotation[r][c] - frame[c][r]).abs() < 1e-9, "{r} {c}");
            }
        }
    }

    #[test]
    fn samples_lie_on_their_shapes_with_unit_normals() {
        let mut rng = stream(3, &[]);
        let ellipsoid = Shape::Ellipsoid {
            centre: [0.1, 0.0, 0.2],
            radii: [0.3, 0.1, 0.05],
            half: -1,
        };
        for _ in 0..200 {
            let (p, n) = sample(&ellipsoid, &mut rng);
            let e =
                ((p[0] - 0.1) / 0.3).powi(2) + (p[1] / 0.1).powi(2) + ((p[2] - 0.2) / 0.05).powi(2);
            assert!((e - 1.0).abs() < 1e-9 && p[2] <= 0.2 + 1e-12);
            assert!((dot(n, n) - 1.0).abs() < 1e-9);
        }
        let sphere = Shape::Ellipsoid {
            centre: [0.0; 3],
            radii: [1.0; 3],
            half: 0,
        };
        assert!((area(&sphere) - 4.0 * PI).abs() < 1e-9);
        let cylinder = Shape::Cylinder {
            centre: [0.0; 2],
            radius: 1.0,
            z0: 0.0,
            z1: 2.0,
            bottom: true,
            top: false,
        };
        assert!((area(&cylinder) - 5.0 * PI).abs() < 1e-12);
    }
}
