//! Mount transform, depth projection (against analytic values), voxel
//! downsampling, timing helpers and intrinsics files.

use sepf_ingest::depth::{
    decode_depth_png, depth_to_points, encode_depth_png, DepthImage, DepthOptions, Intrinsics,
};
use sepf_ingest::timing::{
    natural_cmp, parse_time_ns, parse_timestamps, recorded_gaps, time_from_name, TimeUnit,
};
use sepf_ingest::transform::{parse_triple, Mount};
use sepf_ingest::voxel::voxel_downsample;
use sepf_ingest::{Location, Vec3};

fn close(a: Vec3, b: Vec3) -> bool {
    (a - b).abs().max_element() < 1e-5
}

#[test]
fn mount_translation_and_each_rotation_axis() {
    let p = Vec3::new(1.0, 0.0, 0.0);
    let t = Mount::from_xyz_rpy_deg([0.1, -0.2, 0.3], [0.0, 0.0, 0.0]);
    assert!(close(t.apply(p), Vec3::new(1.1, -0.2, 0.3)));
    // Yaw +90: sensor forward points to body left.
    let yaw = Mount::from_xyz_rpy_deg([0.0; 3], [0.0, 0.0, 90.0]);
    assert!(close(yaw.apply(p), Vec3::new(0.0, 1.0, 0.0)));
    // Pitch +90 (about y, right-handed): forward goes to down.
    let pitch = Mount::from_xyz_rpy_deg([0.0; 3], [0.0, 90.0, 0.0]);
    assert!(close(pitch.apply(p), Vec3::new(0.0, 0.0, -1.0)));
    // Roll +90: left goes to up.
    let roll = Mount::from_xyz_rpy_deg([0.0; 3], [90.0, 0.0, 0.0]);
    assert!(close(roll.apply(Vec3::Y), Vec3::Z));
}

#[test]
fn mount_order_is_roll_then_pitch_then_yaw_about_fixed_axes() {
    // R = Rz(90) Ry(90) Rx(0): x -> (Ry) -z -> (Rz) -z; y -> (Ry) y -> (Rz) -x.
    let m = Mount::from_xyz_rpy_deg([0.0; 3], [0.0, 90.0, 90.0]);
    assert!(close(m.apply(Vec3::X), Vec3::new(0.0, 0.0, -1.0)));
    assert!(close(m.apply(Vec3::Y), Vec3::new(-1.0, 0.0, 0.0)));
    // Roll 90 then yaw 90: y -> (Rx) z -> (Rz) z; z -> (Rx) -y -> (Rz) x.
    let m = Mount::from_xyz_rpy_deg([0.0; 3], [90.0, 0.0, 90.0]);
    assert!(close(m.apply(Vec3::Y), Vec3::Z));
    assert!(close(m.apply(Vec3::Z), Vec3::X));
    let mut pts = vec![Vec3::Y, Vec3::Z, Vec3::splat(f32::NAN)];
    m.apply_all(&mut pts);
    assert!(close(pts[0], Vec3::Z) && close(pts[1], Vec3::X) && pts[2].is_nan());
    assert!(Mount::default().is_identity() && !m.is_identity());
}

#[test]
fn parse_triple_rules() {
    assert_eq!(
        parse_triple("--mount-xyz", "0.1, -2,3e-1").unwrap(),
        [0.1, -2.0, 0.3]
    );
    assert!(parse_triple("--mount-xyz", "1,2")
        .unwrap_err()
        .contains("three"));
    assert!(parse_triple("--mount-rpy-deg", "1,x,2")
        .unwrap_err()
        .contains("\"x\""));
    assert!(parse_triple("--mount-rpy-deg", "1,inf,2")
        .unwrap_err()
        .contains("finite"));
}

const K: Intrinsics = Intrinsics {
    fx: 500.0,
    fy: 400.0,
    cx: 2.0,
    cy: 1.0,
};

#[test]
fn depth_projection_matches_the_pinhole_model() {
    // 5 × 3 image; principal point at (2, 1).
    let mut data = vec![0u16; 15];
    data[7] = 2000; // (u 2, v 1): on the axis, 2 m ahead
    data[4] = 1000; // (u 4, v 0): right and up of centre, 1 m
    data[10] = 500; // (u 0, v 2): left and down, 0.5 m
    let image = DepthImage {
        width: 5,
        height: 3,
        data,
    };
    let pts = depth_to_points(&image, &K, &DepthOptions::default());
    assert_eq!(pts.len(), 3, "zero pixels are no return");
    // Row-major order: (4,0), (2,1), (0,2).
    // (4,0) z=1: x_opt = (4-2)/500 = 0.004 (right), y_opt = (0-1)/400 = -0.0025 (up)
    assert!(
        close(pts[0], Vec3::new(1.0, -0.004, 0.0025)),
        "{:?}",
        pts[0]
    );
    assert!(close(pts[1], Vec3::new(2.0, 0.0, 0.0)), "{:?}", pts[1]);
    // (0,2) z=0.5: x_opt = -2/500*0.5 = -0.002 (left → +y), y_opt = 1/400*0.5 (down → -z)
    assert!(
        close(pts[2], Vec3::new(0.5, 0.002, -0.00125)),
        "{:?}",
        pts[2]
    );

    let far = DepthOptions {
        depth_scale: 0.001,
        max_depth_m: Some(1.5),
    };
    assert_eq!(depth_to_points(&image, &K, &far).len(), 2);
    let in_cm = DepthOptions {
        depth_scale: 0.01,
        max_depth_m: None,
    };
    assert!(close(
        depth_to_points(&image, &K, &in_cm)[1],
        Vec3::new(20.0, 0.0, 0.0)
    ));
}

#[test]
fn depth_of_a_wall_is_planar_in_body_frame() {
    // A fronto-parallel wall at 3 m fills the image: every point has x = 3,
    // and the lateral extent is z·(u−cx)/fx at the image edges.
    let k = Intrinsics {
        fx: 100.0,
        fy: 100.0,
        cx: 31.5,
        cy: 23.5,
    };
    let image = DepthImage {
        width: 64,
        height: 48,
        data: vec![3000; 64 * 48],
    };
    let pts = depth_to_points(&image, &k, &DepthOptions::default());
    assert_eq!(pts.len(), 64 * 48);
    assert!(pts.iter().all(|p| (p.x - 3.0).abs() < 1e-6));
    let max_left = pts.iter().map(|p| p.y).fold(f32::MIN, f32::max);
    assert!((max_left - 3.0 * 31.5 / 100.0).abs() < 1e-5, "{max_left}");
    // Through a mount 0.2 m ahead of the centre, pitched down 10°:
    // the image centre ray hits below the horizon.
    let m = Mount::from_xyz_rpy_deg([0.2, 0.0, 0.0], [0.0, 10.0, 0.0]);
    let centre = m.apply(Vec3::new(3.0, 0.0, 0.0));
    let (s, c) = 10f32.to_radians().sin_cos();
    assert!(close(centre, Vec3::new(0.2 + 3.0 * c, 0.0, -3.0 * s)));
}

#[test]
fn depth_png_round_trip_and_refusals() {
    let image = DepthImage {
        width: 3,
        height: 2,
        data: vec![0, 1, 65535, 1000, 2, 300],
    };
    let png = encode_depth_png(&image);
    assert_eq!(decode_depth_png("d.png", &png).unwrap(), image);
    // An 8-bit PNG is refused with the rule.
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, 2, 2);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()
            .unwrap()
            .write_image_data(&[1, 2, 3, 4])
            .unwrap();
    }
    let e = decode_depth_png("eight.png", &out).unwrap_err();
    assert!(e.rule.contains("must be 16-bit grayscale"), "{e}");
    assert_eq!(e.file, "eight.png");
    assert!(decode_depth_png("junk.png", b"\x89PNGjunk").is_err());
}

#[test]
fn intrinsics_from_list_toml_and_json() {
    assert_eq!(Intrinsics::parse_list("500, 400,2,1").unwrap(), K);
    assert!(Intrinsics::parse_list("500,400,2").is_err());
    assert!(Intrinsics::parse_list("0,400,2,1")
        .unwrap_err()
        .contains("> 0"));
    let toml = "fx = 500.0\nfy = 400.0\ncx = 2.0\ncy = 1.0\n";
    assert_eq!(Intrinsics::parse_file("k.toml", toml).unwrap(), K);
    let json = r#"{"fx": 500, "fy": 400, "cx": 2, "cy": 1}"#;
    assert_eq!(Intrinsics::parse_file("k.json", json).unwrap(), K);
    let e = Intrinsics::parse_file("k.toml", "fx = 500.0\nfy = 400.0\ncx = 2.0\nky = 1.0\n")
        .unwrap_err();
    assert_eq!(e.file, "k.toml");
    assert_eq!(e.at, Location::Line(4), "{e}");
    let e = Intrinsics::parse_file("k.json", "{\"fx\": -1, \"fy\": 1, \"cx\": 0, \"cy\": 0}")
        .unwrap_err();
    assert!(e.rule.contains("> 0"), "{e}");
}

#[test]
fn voxel_keeps_the_nearest_point_per_voxel() {
    let sensor = Vec3::ZERO;
    let pts = vec![
        Vec3::new(2.05, 0.01, 0.01), // voxel (20,0,0) at 0.1 m, farther
        Vec3::new(2.01, 0.02, 0.02), // same voxel, nearer: kept
        Vec3::new(2.09, 0.09, 0.09), // same voxel, farthest
        Vec3::new(3.0, 0.0, 0.0),    // its own voxel
        Vec3::new(f32::NAN, 0.0, 0.0),
        Vec3::new(-0.05, -0.05, 0.0), // negative coordinates: voxel (-1,-1,0)
        Vec3::new(-0.01, -0.01, 0.0), // same voxel, nearer: kept
    ];
    let out = voxel_downsample(&pts, 0.1, sensor);
    assert_eq!(
        out,
        vec![
            Vec3::new(2.01, 0.02, 0.02),
            Vec3::new(3.0, 0.0, 0.0),
            Vec3::new(-0.01, -0.01, 0.0)
        ]
    );
    // Nearest to the reference, not to the origin: from a sensor at x = 3
    // the farthest-from-origin point of the first voxel is the nearest.
    let out = voxel_downsample(&pts[..3], 0.1, Vec3::new(3.0, 0.0, 0.0));
    assert_eq!(out, vec![Vec3::new(2.09, 0.09, 0.09)]);
    // Disabled: finite points unchanged.
    assert_eq!(voxel_downsample(&pts, 0.0, sensor).len(), 6);
}

#[test]
fn voxel_bounds_the_count_and_never_moves_the_nearest_surface_away() {
    // A dense wall at x = 2 (1 mm grid over 1 m × 1 m) down to 5 cm voxels.
    let mut pts = Vec::new();
    for i in 0..200 {
        for j in 0..200 {
            pts.push(Vec3::new(
                2.0 + (i * j % 7) as f32 * 1e-3,
                i as f32 * 5e-3,
                j as f32 * 5e-3,
            ));
        }
    }
    let out = voxel_downsample(&pts, 0.05, Vec3::ZERO);
    assert_eq!(out.len(), 20 * 20, "one point per occupied voxel");
    let nearest_in = pts.iter().map(|p| p.length()).fold(f32::MAX, f32::min);
    let nearest_out = out.iter().map(|p| p.length()).fold(f32::MAX, f32::min);
    assert_eq!(nearest_in, nearest_out, "the closest return survives");
    assert!(out.iter().all(|p| pts.contains(p)), "only real points");
}

#[test]
fn time_values_and_names() {
    assert_eq!(parse_time_ns("123"), Some(123));
    assert_eq!(parse_time_ns("1.5"), Some(1_500_000_000));
    assert_eq!(
        parse_time_ns("1700000000.000000001"),
        Some(1_700_000_000_000_000_001)
    );
    assert_eq!(parse_time_ns(".25"), Some(250_000_000));
    for bad in ["", ".", "1e3", "-1", "1.2.3", "x"] {
        assert_eq!(parse_time_ns(bad), None, "{bad:?}");
    }
    assert_eq!(
        time_from_name("frame_000123", TimeUnit::Ms),
        Some(123_000_000)
    );
    assert_eq!(
        time_from_name("scan_1700000000.125", TimeUnit::S),
        Some(1_700_000_000_125_000_000)
    );
    assert_eq!(time_from_name("cam2_0042", TimeUnit::Ns), Some(42));
    assert_eq!(time_from_name("depth", TimeUnit::Ns), None);
    assert_eq!("us".parse::<TimeUnit>(), Ok(TimeUnit::Us));
    assert!("min".parse::<TimeUnit>().is_err());
}

#[test]
fn natural_order() {
    let mut names = vec![
        "f10.pcd", "f2.pcd", "f1.pcd", "f02b.pcd", "a.pcd", "f002.pcd",
    ];
    names.sort_by(|a, b| natural_cmp(a, b));
    assert_eq!(
        names,
        vec!["a.pcd", "f1.pcd", "f2.pcd", "f002.pcd", "f02b.pcd", "f10.pcd"]
    );
}

#[test]
fn timestamps_file_and_gaps() {
    let t = parse_timestamps("ts.txt", "# recorded\n0.0\n0.1 # comment\n\n0.25\n").unwrap();
    assert_eq!(
        t.iter().map(|l| l.time_ns).collect::<Vec<_>>(),
        vec![0, 100_000_000, 250_000_000]
    );
    let named = parse_timestamps("ts.txt", "b.pcd 20\na.pcd 10\n").unwrap();
    assert_eq!(named[1].name.as_deref(), Some("a.pcd"));
    let e = parse_timestamps("ts.txt", "a.pcd 1\n2\n").unwrap_err();
    assert_eq!(e.at, Location::Line(2));
    let e = parse_timestamps("ts.txt", "1\n2 3 4\n").unwrap_err();
    assert_eq!((e.file.as_str(), e.at), ("ts.txt", Location::Line(2)));
    let e = parse_timestamps("ts.txt", "1\nsoon\n").unwrap_err();
    assert!(e.rule.contains("\"soon\""), "{e}");
    let names: Vec<String> = ["a", "b", "c"].map(String::from).to_vec();
    assert_eq!(recorded_gaps(&[5, 5, 9], &names).unwrap(), vec![0, 4]);
    let e = recorded_gaps(&[5, 9, 7], &names).unwrap_err();
    assert_eq!(e.file, "c");
    assert!(e.rule.contains("before the previous frame"), "{e}");
}
