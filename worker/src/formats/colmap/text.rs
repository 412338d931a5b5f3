//! The text forms of a COLMAP model, `cameras.txt` and `images.txt`.

use super::{CameraModel, ColmapCamera, ColmapCameras, ColmapImage, ColmapImages, ColmapPoint2D};
use crate::formats::FormatError;

/// Lines of a COLMAP text file that are neither blank nor comments, with 1-based numbers.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

fn utf8<'a>(bytes: &'a [u8], file: &str) -> Result<&'a str, FormatError> {
    std::str::from_utf8(bytes)
        .map_err(|e| FormatError::new(file, format!("expected utf-8 text: {e}")))
}

fn number<T: std::str::FromStr>(token: Option<&str>, line: usize, what: &str) -> Result<T, String> {
    let token = token.ok_or_else(|| format!("line {line}: expected {what}, the line ends"))?;
    token
        .parse()
        .map_err(|_| format!("line {line}: expected {what}, got '{token}'"))
}

/// Reads `cameras.txt`: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS…` per line.
pub fn read_cameras_txt(bytes: &[u8], file: &str) -> Result<ColmapCameras, FormatError> {
    let mut cameras = Vec::new();
    for (line, text) in data_lines(utf8(bytes, file)?) {
        let parse = || -> Result<ColmapCamera, String> {
            let mut tokens = text.split_whitespace();
            let id = number(tokens.next(), line, "a camera id")?;
            let model_name = tokens.next().unwrap_or_default();
            let model = CameraModel::from_name(model_name).ok_or_else(|| {
                format!("line {line}: expected a camera model name, got '{model_name}'")
            })?;
            let width = number(tokens.next(), line, "a width")?;
            let height = number(tokens.next(), line, "a height")?;
            let params: Vec<f64> = tokens
                .map(|t| number(Some(t), line, "a parameter"))
                .collect::<Result<_, _>>()?;
            if params.len() != model.num_params() {
                return Err(format!(
                    "line {line}: expected {} parameters for {model_name}, got {}",
                    model.num_params(),
                    params.len()
                ));
            }
            Ok(ColmapCamera {
                id,
                model,
                width,
                height,
                params,
            })
        };
        cameras.push(parse().map_err(|problem| FormatError::new(file, problem))?);
    }
    Ok(ColmapCameras {
        file: file.into(),
        cameras,
    })
}

/// Reads `images.txt`: per image a line `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` and
/// a line of `X Y POINT3D_ID` triples (possibly empty).
pub fn read_images_txt(bytes: &[u8], file: &str) -> Result<ColmapImages, FormatError> {
    let text = utf8(bytes, file)?;
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    let mut images = Vec::new();
    while let Some((line, head)) = lines.next() {
        if head.is_empty() || head.starts_with('#') {
            continue;
        }
        // The keypoint line always follows, even when empty (as COLMAP writes it).
        let points_line = lines.next().map_or("", |(_, l)| l);
        let parse = || -> Result<ColmapImage, String> {
            let tokens: Vec<&str> = head.split_whitespace().collect();
            let mut fields = tokens.iter().copied();
            let id = number(fields.next(), line, "an image id")?;
            let mut qvec = [0.0; 4];
            for q in &mut qvec {
                *q = number(fields.next(), line, "a quaternion component")?;
            }
            let mut tvec = [0.0; 3];
            for t in &mut tvec {
                *t = number(fields.next(), line, "a translation component")?;
            }
            let camera_id = number(fields.next(), line, "a camera id")?;
            let name = tokens.get(9..).unwrap_or_default().join(" ");
            if name.is_empty() {
                return Err(format!(
                    "line {line}: expected an image name, the line ends"
                ));
            }
            let values: Vec<&str> = points_line.split_whitespace().collect();
            if !values.len().is_multiple_of(3) {
                return Err(format!(
                    "line {}: expected x y point3d_id triples, got {} values",
                    line + 1,
                    values.len()
                ));
            }
            let points2d = values
                .chunks_exact(3)
                .map(|v| {
                    Ok(ColmapPoint2D {
                        xy: [
                            number(Some(v[0]), line + 1, "a point x")?,
                            number(Some(v[1]), line + 1, "a point y")?,
                        ],
                        point3d_id: number(Some(v[2]), line + 1, "a point3d id")?,
                    })
                })
                .collect::<Result<_, String>>()?;
            Ok(ColmapImage {
                id,
                qvec,
                tvec,
                camera_id,
                name,
                points2d,
            })
        };
        images.push(parse().map_err(|problem| FormatError::new(file, problem))?);
    }
    Ok(ColmapImages {
        file: file.into(),
        images,
    })
}
