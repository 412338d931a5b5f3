//! Our own `cameras.json` (docs/protocol.md §2): `{"cameras": [CameraRecord, …]}`, validated.

use super::FormatError;
use nrgs_schemas::{CameraRecord, CamerasFile};
use std::collections::HashSet;

/// How far RᵀR may be from the identity (largest element) and det R from 1.
pub const ROTATION_TOLERANCE: f64 = 1e-4;

/// Reads and validates `cameras.json`. Refused: a JSON or schema error (with its line and
/// column), no camera, an empty or repeated name, a zero size, a focal length that is not
/// finite and positive, a non-finite principal point, a matrix whose 3×3 part is not a
/// rotation or whose last row is not `0 0 0 1`. Cameras are kept in file order.
pub fn read_cameras_json(bytes: &[u8], file: &str) -> Result<CamerasFile, FormatError> {
    let cameras: CamerasFile = serde_json::from_slice(bytes).map_err(|error| {
        let message = error.to_string();
        let message = message
            .split(" at line ")
            .next()
            .unwrap_or(&message)
            .to_string();
        FormatError::new(
            file,
            format!(
                "invalid cameras json at line {}, column {}: {message}",
                error.line(),
                error.column()
            ),
        )
    })?;
    if cameras.cameras.is_empty() {
        return Err(FormatError::new(
            file,
            "expected at least one camera, got none",
        ));
    }
    let mut names = HashSet::new();
    for (index, camera) in cameras.cameras.iter().enumerate() {
        validate(camera).map_err(|problem| {
            FormatError::new(
                file,
                format!("camera {index} ('{}'): {problem}", camera.name),
            )
        })?;
        if !names.insert(camera.name.as_str()) {
            return Err(FormatError::new(
                file,
                format!(
                    "expected unique camera names, '{}' appears twice",
                    camera.name
                ),
            ));
        }
    }
    Ok(cameras)
}

/// Writes `cameras.json`, pretty-printed.
pub fn write_cameras_json(cameras: &CamerasFile) -> Vec<u8> {
    // Serializing plain numbers, strings and enums cannot fail.
    serde_json::to_vec_pretty(cameras).unwrap_or_default()
}

/// Checks one camera; the message says what was expected and what came.
pub fn validate(camera: &CameraRecord) -> Result<(), String> {
    if camera.name.is_empty() {
        return Err("expected a non-empty name".into());
    }
    if camera.width == 0 || camera.height == 0 {
        return Err(format!(
            "expected a positive width and height, got {}×{}",
            camera.width, camera.height
        ));
    }
    for (what, value) in [("fx", camera.fx), ("fy", camera.fy)] {
        if !(value.is_finite() && value > 0.0) {
            return Err(format!(
                "expected a finite positive focal length {what}, got {value}"
            ));
        }
    }
    if !(camera.cx.is_finite() && camera.cy.is_finite()) {
        return Err(format!(
            "expected a finite principal point, got ({}, {})",
            camera.cx, camera.cy
        ));
    }
    let m = &camera.world_to_camera;
    if !m.iter().flatten().all(|v| v.is_finite()) {
        return Err("expected a finite world_to_camera matrix".into());
    }
    if m[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!(
            "expected world_to_camera's last row to be 0 0 0 1, got {:?}",
            m[3]
        ));
    }
    let mut worst: f64 = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| m[k][i] * m[k][j]).sum();
            worst = worst.max((dot - if i == j { 1.0 } else { 0.0 }).abs());
        }
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if worst > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
        return Err(format!(
            "expected world_to_camera's 3×3 part to be a rotation (|RᵀR − I| ≤ {ROTATION_TOLERANCE}, det 1), got |RᵀR − I| = {worst:.2e}, det {det:.6}"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formats::test_support::fuzz;
    use nrgs_schemas::Split;

    fn camera(name: &str) -> CameraRecord {
        CameraRecord {
            name: name.into(),
            width: 648,
            height: 420,
            fx: 500.0,
            fy: 480.0,
            cx: 324.0,
            cy: 210.0,
            world_to_camera: [
                [0.0, -1.0, 0.0, 1.0],
                [1.0, 0.0, 0.0, 2.0],
                [0.0, 0.0, 1.0, 3.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            split: Split::Train,
        }
    }

    fn problem_with(edit: impl FnOnce(&mut CameraRecord)) -> String {
        let mut file = CamerasFile {
            cameras: vec![camera("a"), camera("b")],
        };
        edit(&mut file.cameras[1]);
        read_cameras_json(&write_cameras_json(&file), "cameras.json")
            .unwrap_err()
            .problem
    }

    #[test]
    fn a_valid_file_round_trips() {
        let mut file = CamerasFile {
            cameras: vec![camera("frame_00001"), camera("frame_00002")],
        };
        file.cameras[1].split = Split::Test;
        assert_eq!(
            read_cameras_json(&write_cameras_json(&file), "cameras.json").unwrap(),
            file
        );
    }

    #[test]
    fn invalid_cameras_are_named() {
        assert_eq!(
            problem_with(|c| c.fx = 0.0),
            "camera 1 ('b'): expected a finite positive focal length fx, got 0"
        );
        assert!(problem_with(|c| c.fy = -1.0).contains("fy, got -1"));
        assert!(
            problem_with(|c| c.width = 0)
                .contains("expected a positive width and height, got 0×420")
        );
        assert!(problem_with(|c| c.world_to_camera[3][0] = 0.5).contains("last row"));
        assert!(problem_with(|c| c.world_to_camera[0][0] = 0.1).contains("to be a rotation"));
        // A reflection is orthonormal but not a rotation.
        assert!(problem_with(|c| c.world_to_camera[2][2] = -1.0).contains("det -1"));
        assert!(problem_with(|c| c.name = "a".into()).contains("'a' appears twice"));
        // Within tolerance passes.
        let mut file = CamerasFile {
            cameras: vec![camera("a")],
        };
        file.cameras[0].world_to_camera[0][1] = -1.0 + 2e-5;
        assert!(read_cameras_json(&write_cameras_json(&file), "c.json").is_ok());
    }

    #[test]
    fn json_errors_carry_line_and_column() {
        let error =
            read_cameras_json(b"{\"cameras\": [\n  {\"name\": 3}\n]}", "c.json").unwrap_err();
        assert!(
            error
                .problem
                .starts_with("invalid cameras json at line 2, column"),
            "{error}"
        );
        let error = read_cameras_json(b"{\"cameras\": []}", "c.json").unwrap_err();
        assert_eq!(error.problem, "expected at least one camera, got none");
        let text = String::from_utf8(write_cameras_json(&CamerasFile {
            cameras: vec![camera("a")],
        }))
        .unwrap();
        let error = read_cameras_json(text.replace("\"fy\"", "\"focal\"").as_bytes(), "c.json")
            .unwrap_err();
        assert!(error.problem.contains("unknown field `focal`"), "{error}");
    }

    #[test]
    fn fuzzed_cameras_json_never_panics() {
        let valid = write_cameras_json(&CamerasFile {
            cameras: vec![camera("a"), camera("b")],
        });
        fuzz(&valid, 300, 5, |b| read_cameras_json(b, "c.json"));
    }
}
