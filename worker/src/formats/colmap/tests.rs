use super::*;
use crate::formats::test_support::fuzz;

fn cameras() -> Vec<ColmapCamera> {
    vec![
        ColmapCamera {
            id: 1,
            model: CameraModel::Pinhole,
            width: 648,
            height: 420,
            params: vec![500.0, 480.0, 320.0, 200.0],
        },
        ColmapCamera {
            id: 7,
            model: CameraModel::SimpleRadial,
            width: 100,
            height: 50,
            params: vec![90.0, 51.0, 26.0, 0.01],
        },
        ColmapCamera {
            id: 3,
            model: CameraModel::Opencv,
            width: 64,
            height: 32,
            params: vec![40.0, 41.0, 30.0, 15.0, 0.1, 0.2, 0.3, 0.4],
        },
    ]
}

fn images() -> Vec<ColmapImage> {
    let half = std::f64::consts::FRAC_1_SQRT_2;
    vec![
        ColmapImage {
            id: 2,
            qvec: [half, 0.0, 0.0, half],
            tvec: [1.0, 2.0, 3.0],
            camera_id: 1,
            name: "images/frame_00002.jpg".into(),
            points2d: vec![
                ColmapPoint2D {
                    xy: [1.5, 2.5],
                    point3d_id: 9,
                },
                ColmapPoint2D {
                    xy: [3.0, 4.0],
                    point3d_id: -1,
                },
            ],
        },
        ColmapImage {
            id: 1,
            qvec: [2.0, 0.0, 0.0, 0.0],
            tvec: [0.0; 3],
            camera_id: 7,
            name: "frame_00001.png".into(),
            points2d: vec![],
        },
    ]
}

const CAMERAS_TXT: &str = "# Camera list with one line of data per camera:\n\
    #   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n\
    1 PINHOLE 648 420 500 480 320 200\n\
    7 SIMPLE_RADIAL 100 50 90 51 26 0.01\n\
    \n\
    3 OPENCV 64 32 40 41 30 15 0.1 0.2 0.3 0.4\n";

const IMAGES_TXT: &str = "# Image list with two lines of data per image:\n\
    2 0.7071067811865476 0 0 0.7071067811865476 1 2 3 1 images/frame_00002.jpg\n\
    1.5 2.5 9 3 4 -1\n\
    1 2 0 0 0 0 0 0 7 frame_00001.png\n\
    \n";

#[test]
fn binary_files_round_trip() {
    let read = read_cameras_bin(&write_cameras_bin(&cameras()), "cameras.bin").unwrap();
    assert_eq!(
        (read.file.as_str(), read.cameras),
        ("cameras.bin", cameras())
    );
    let read = read_images_bin(&write_images_bin(&images()), "images.bin").unwrap();
    assert_eq!(read.images, images());
}

#[test]
fn text_files_read_like_binary_ones() {
    assert_eq!(
        read_cameras_txt(CAMERAS_TXT.as_bytes(), "cameras.txt")
            .unwrap()
            .cameras,
        cameras()
    );
    let read = read_images_txt(IMAGES_TXT.as_bytes(), "images.txt")
        .unwrap()
        .images;
    assert_eq!(read.len(), 2);
    assert_eq!(
        (read[0].name.as_str(), read[0].points2d.as_slice()),
        ("images/frame_00002.jpg", images()[0].points2d.as_slice())
    );
    assert_eq!(read[1], images()[1]);
    let error = read_cameras_txt(b"1 PINHOLE 10 10 5 5 5\n", "c.txt").unwrap_err();
    assert_eq!(
        error.problem,
        "line 1: expected 4 parameters for PINHOLE, got 3"
    );
    let error = read_cameras_txt(b"1 KANNALA 10 10 5\n", "c.txt").unwrap_err();
    assert_eq!(
        error.problem,
        "line 1: expected a camera model name, got 'KANNALA'"
    );
    let error = read_images_txt(b"1 1 0 0 0 0 0 0 1\n\n", "i.txt").unwrap_err();
    assert_eq!(
        error.problem,
        "line 1: expected an image name, the line ends"
    );
}

#[test]
fn records_follow_the_protocol() {
    let (cams, imgs) = (
        ColmapCameras {
            file: "cameras.bin".into(),
            cameras: cameras(),
        },
        ColmapImages {
            file: "images.bin".into(),
            images: images(),
        },
    );
    let test: HashSet<String> = ["frame_00002".to_string()].into();
    let records = colmap_cameras(&cams, &imgs, PrincipalPoint::ImageCentre, &test).unwrap();
    let names: Vec<&str> = records.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["frame_00001", "frame_00002"], "sorted by stem");
    let (first, second) = (&records[0], &records[1]);
    assert_eq!((first.split, second.split), (Split::Train, Split::Test));
    assert_eq!(
        (first.fx, first.fy, first.cx, first.cy),
        (90.0, 90.0, 50.0, 25.0),
        "simple radial, centre"
    );
    assert_eq!(
        (
            second.width,
            second.height,
            second.fx,
            second.fy,
            second.cx,
            second.cy
        ),
        (648, 420, 500.0, 480.0, 324.0, 210.0)
    );
    assert_eq!(
        first.world_to_camera,
        [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0]
        ]
    );
    // 90° about z: R = [[0, −1, 0], [1, 0, 0], [0, 0, 1]].
    let expected = [
        [0.0, -1.0, 0.0, 1.0],
        [1.0, 0.0, 0.0, 2.0],
        [0.0, 0.0, 1.0, 3.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    for (row, want) in second.world_to_camera.iter().zip(expected) {
        for (v, w) in row.iter().zip(want) {
            assert!((v - w).abs() < 1e-12, "{:?}", second.world_to_camera);
        }
    }
    // Centre −Rᵀ t = −(2, −1, 3).
    let centre = second.centre();
    assert!(
        (centre[0] + 2.0).abs() < 1e-12
            && (centre[1] - 1.0).abs() < 1e-12
            && (centre[2] + 3.0).abs() < 1e-12
    );

    let stored = colmap_cameras(&cams, &imgs, PrincipalPoint::AsStored, &HashSet::new()).unwrap();
    assert_eq!(
        (stored[1].cx, stored[1].cy, stored[1].split),
        (320.0, 200.0, Split::Train)
    );
}

#[test]
fn unsupported_models_missing_cameras_and_bad_poses_are_refused() {
    let mut cams = ColmapCameras {
        file: "cameras.bin".into(),
        cameras: cameras(),
    };
    let mut imgs = ColmapImages {
        file: "images.bin".into(),
        images: images(),
    };
    let none = HashSet::new();
    cams.cameras[0] = ColmapCamera {
        id: 1,
        model: CameraModel::OpencvFisheye,
        width: 4,
        height: 4,
        params: vec![1.0; 8],
    };
    let error = colmap_cameras(&cams, &imgs, PrincipalPoint::ImageCentre, &none).unwrap_err();
    assert_eq!(error.file, "cameras.bin");
    assert!(
        error.problem.starts_with(
            "camera 1: unsupported camera model OPENCV_FISHEYE; supported: SIMPLE_PINHOLE"
        ),
        "{error}"
    );

    cams.cameras = cameras();
    imgs.images[1].camera_id = 42;
    let error = colmap_cameras(&cams, &imgs, PrincipalPoint::ImageCentre, &none).unwrap_err();
    assert_eq!(
        error.to_string(),
        "images.bin: image 1 (frame_00001.png): expected a camera with id 42 in cameras.bin, there is none"
    );

    imgs.images = images();
    imgs.images[0].qvec = [0.0; 4];
    let error = colmap_cameras(&cams, &imgs, PrincipalPoint::ImageCentre, &none).unwrap_err();
    assert!(
        error.problem.contains("non-zero finite quaternion"),
        "{error}"
    );

    imgs.images = images();
    cams.cameras[0].params[0] = 0.0;
    let error = colmap_cameras(&cams, &imgs, PrincipalPoint::ImageCentre, &none).unwrap_err();
    assert!(
        error
            .problem
            .contains("expected finite positive focal lengths, got fx 0"),
        "{error}"
    );
}

#[test]
fn corrupt_binary_files_are_refused() {
    let mut bytes = write_cameras_bin(&cameras());
    bytes[12] = 99; // first camera's model id
    let error = read_cameras_bin(&bytes, "cameras.bin").unwrap_err();
    assert_eq!(
        error.problem,
        "camera 1 (record 0): expected a camera model id 0..=10, got 99"
    );
    let error = read_cameras_bin(&u64::MAX.to_le_bytes(), "cameras.bin").unwrap_err();
    assert_eq!(
        error.problem,
        "the camera count is 18446744073709551615, but only 0 bytes follow"
    );
    let bytes = write_images_bin(&images());
    let error = read_images_bin(&bytes[..bytes.len() - 3], "images.bin").unwrap_err();
    assert!(
        error.problem.starts_with("image 1: the point count is 0")
            || error.problem.starts_with("expected"),
        "{error}"
    );
}

#[test]
fn fuzzed_colmap_files_never_panic() {
    fuzz(&write_cameras_bin(&cameras()), 200, 1, |b| {
        read_cameras_bin(b, "c.bin")
    });
    fuzz(&write_images_bin(&images()), 200, 2, |b| {
        read_images_bin(b, "i.bin")
    });
    fuzz(CAMERAS_TXT.as_bytes(), 200, 3, |b| {
        read_cameras_txt(b, "c.txt")
    });
    fuzz(IMAGES_TXT.as_bytes(), 200, 4, |b| {
        read_images_txt(b, "i.txt")
    });
}
