//! PCD and PLY parsers against small golden files the tests write
//! themselves, and their errors (file, line/byte, rule).

use std::path::Path;

use sepf_ingest::pcd::{parse_pcd, write_pcd, PcdData};
use sepf_ingest::ply::{parse_ply, write_ply, PlyFormat};
use sepf_ingest::source::{load_frame, LoadOptions};
use sepf_ingest::{IngestError, Location, Vec3};

fn pts() -> Vec<Vec3> {
    vec![
        Vec3::new(1.0, 2.0, 3.0),
        Vec3::new(-0.5, 0.25, 10.125),
        Vec3::new(4.0, -3.0, 0.0),
    ]
}

/// PCL-style header with extra fields around x y z, in a shuffled order.
const PCD_ASCII_SHUFFLED: &str = "\
# .PCD v0.7 - Point Cloud Data file format
# timestamp 1700000000.25
VERSION 0.7
FIELDS intensity z rgb y x ring
SIZE 4 4 4 8 4 2
TYPE F F U F F U
COUNT 1 1 1 1 1 1
WIDTH 2
HEIGHT 1
VIEWPOINT 0 0 0 1 0 0 0
POINTS 2
DATA ascii
0.5 3 4278190080 2 1 7
9 -1.5 0 nan 0.125 3
";

#[test]
fn pcd_ascii_fields_at_any_position_and_timestamp_comment() {
    let c = parse_pcd("shuffled.pcd", PCD_ASCII_SHUFFLED.as_bytes()).unwrap();
    assert_eq!(c.data, PcdData::Ascii);
    assert_eq!(c.points[0], Vec3::new(1.0, 2.0, 3.0));
    assert_eq!(c.points[1].x, 0.125);
    assert!(c.points[1].y.is_nan(), "nan tokens are kept as NaN");
    assert_eq!(c.points[1].z, -1.5);
    assert_eq!(c.timestamp_ns, Some(1_700_000_000_250_000_000));
}

#[test]
fn pcd_binary_with_padding_fields_and_doubles() {
    // FIELDS x pad(u8 ×3) y(F8) z intensity(F4)
    let mut bytes = b"VERSION .7\nFIELDS x _ y z intensity\nSIZE 4 1 8 4 4\nTYPE F U F F F\n\
COUNT 1 3 1 1 1\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA binary\n"
        .to_vec();
    for p in pts() {
        bytes.extend_from_slice(&p.x.to_le_bytes());
        bytes.extend_from_slice(&[0xEE; 3]);
        bytes.extend_from_slice(&f64::from(p.y).to_le_bytes());
        bytes.extend_from_slice(&p.z.to_le_bytes());
        bytes.extend_from_slice(&42.0f32.to_le_bytes());
    }
    let c = parse_pcd("bin.pcd", &bytes).unwrap();
    assert_eq!(c.data, PcdData::Binary);
    assert_eq!(c.points, pts());
    assert_eq!(c.timestamp_ns, None);
}

#[test]
fn pcd_round_trips_through_the_writer() {
    for data in [PcdData::Ascii, PcdData::Binary] {
        let bytes = write_pcd(&pts(), data, Some(123));
        let c = parse_pcd("rt.pcd", &bytes).unwrap();
        assert_eq!(c.points, pts(), "{data:?}");
        assert_eq!(c.timestamp_ns, Some(123));
    }
}

fn err(file: &str, bytes: &[u8]) -> IngestError {
    parse_pcd(file, bytes).expect_err("must be refused")
}

#[test]
fn pcd_errors_name_file_line_and_rule() {
    // binary_compressed is read (tests/pcd_compressed.rs); other encodings not.
    let unknown = PCD_ASCII_SHUFFLED.replace("DATA ascii", "DATA lzma");
    let e = err("scan.pcd", unknown.as_bytes());
    assert_eq!(e.at, Location::Line(12));
    assert!(
        e.rule
            .contains("\"lzma\" is not ascii, binary or binary_compressed"),
        "{e}"
    );
    assert!(e.to_string().starts_with("scan.pcd:12: DATA"), "{e}");

    let no_z = PCD_ASCII_SHUFFLED.replace("FIELDS intensity z", "FIELDS intensity w");
    let e = err("noz.pcd", no_z.as_bytes());
    assert_eq!(e.at, Location::Line(4));
    assert!(e.rule.contains("no \"z\""), "{e}");

    let bad_value = PCD_ASCII_SHUFFLED.replace("9 -1.5 0 nan", "9 -1.5 0 abc");
    let e = err("val.pcd", bad_value.as_bytes());
    assert_eq!(e.at, Location::Line(14));
    assert!(e.rule.contains("y: \"abc\" is not a number"), "{e}");

    let short_line = PCD_ASCII_SHUFFLED.replace("0.5 3 4278190080 2 1 7", "0.5 3 2 1 7");
    let e = err("short.pcd", short_line.as_bytes());
    assert_eq!(e.at, Location::Line(13));
    assert!(e.rule.contains("has 5 values, the fields need 6"), "{e}");

    let sizes = PCD_ASCII_SHUFFLED.replace("SIZE 4 4 4 8 4 2", "SIZE 4 4 4 8 4");
    let e = err("size.pcd", sizes.as_bytes());
    assert_eq!(e.at, Location::Line(5));

    let int_x = PCD_ASCII_SHUFFLED.replace("TYPE F F U F F U", "TYPE F F U F I U");
    let e = err("intx.pcd", int_x.as_bytes());
    assert!(e.rule.contains("\"x\" must be TYPE F"), "{e}");

    let points = PCD_ASCII_SHUFFLED.replace("POINTS 2", "POINTS 3");
    let e = err("pts.pcd", points.as_bytes());
    assert!(e.rule.contains("differs from WIDTH"), "{e}");

    let e = err("nodata.pcd", b"VERSION 0.7\nFIELDS x y z\n");
    assert!(e.rule.contains("without a DATA line"), "{e}");

    // Truncated binary: the error gives the byte offset of the cut point.
    let full = write_pcd(&pts(), PcdData::Binary, None);
    let header_len = full.len() - 36;
    let e = err("cut.pcd", &full[..full.len() - 5]);
    assert_eq!(e.at, Location::Byte((header_len + 24) as u64), "{e}");
    assert!(e.rule.contains("ends inside point 2"), "{e}");
}

#[test]
fn ply_all_formats_round_trip() {
    for format in [
        PlyFormat::Ascii,
        PlyFormat::BinaryLittleEndian,
        PlyFormat::BinaryBigEndian,
    ] {
        let bytes = write_ply(&pts(), format);
        let (points, f) = parse_ply("rt.ply", &bytes).unwrap();
        assert_eq!(f, format);
        assert_eq!(points, pts(), "{format:?}");
    }
}

#[test]
fn ply_skips_other_properties_and_elements_with_lists() {
    // A binary big-endian mesh: a face element *before* the vertices
    // (lists must be walked), doubles for y, colour bytes in between.
    let mut bytes = b"ply\nformat binary_big_endian 1.0\ncomment mesh\nelement face 2\n\
property list uchar int vertex_indices\nelement vertex 3\nproperty uchar red\nproperty float x\n\
property double y\nproperty float z\nproperty ushort ring\nend_header\n"
        .to_vec();
    for n in [3u8, 4] {
        bytes.push(n);
        for i in 0..n {
            bytes.extend_from_slice(&i32::from(i).to_be_bytes());
        }
    }
    for p in pts() {
        bytes.push(200);
        bytes.extend_from_slice(&p.x.to_be_bytes());
        bytes.extend_from_slice(&f64::from(p.y).to_be_bytes());
        bytes.extend_from_slice(&p.z.to_be_bytes());
        bytes.extend_from_slice(&7u16.to_be_bytes());
    }
    let (points, _) = parse_ply("mesh.ply", &bytes).unwrap();
    assert_eq!(points, pts());

    let ascii = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float z\nproperty uchar r\n\
property list uchar float extra\nproperty float y\nproperty float x\nelement face 1\n\
property list uchar int idx\nend_header\n3 1 2 5 6 2 1\n-1 0 0 -2 -3\n3 0 1 2\n";
    let (points, _) = parse_ply("a.ply", ascii.as_bytes()).unwrap();
    assert_eq!(
        points,
        vec![Vec3::new(1.0, 2.0, 3.0), Vec3::new(-3.0, -2.0, -1.0)]
    );
}

#[test]
fn ply_errors_name_file_position_and_rule() {
    let e = parse_ply("x.ply", b"plyx\n").unwrap_err();
    assert_eq!((e.at, e.file.as_str()), (Location::Line(1), "x.ply"));

    let int_x = "ply\nformat ascii 1.0\nelement vertex 1\nproperty int x\nproperty float y\nproperty float z\nend_header\n1 2 3\n";
    let e = parse_ply("i.ply", int_x.as_bytes()).unwrap_err();
    assert_eq!(e.at, Location::Line(4));
    assert!(e.rule.contains("x must be float or double"), "{e}");

    let no_y = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float z\nend_header\n1 3\n";
    let e = parse_ply("y.ply", no_y.as_bytes()).unwrap_err();
    assert_eq!(e.at, Location::Line(3));
    assert!(e.rule.contains("no property \"y\""), "{e}");

    let bad_tok = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n1 q 3\n";
    let e = parse_ply("t.ply", bad_tok.as_bytes()).unwrap_err();
    assert_eq!(e.at, Location::Line(9));
    assert!(e.rule.contains("y: \"q\""), "{e}");

    let full = write_ply(&pts(), PlyFormat::BinaryLittleEndian);
    let e = parse_ply("cut.ply", &full[..full.len() - 2]).unwrap_err();
    assert_eq!(e.at, Location::Byte((full.len() - 4) as u64), "{e}");
    assert!(e.rule.contains("ends inside vertex 2 of 3"), "{e}");

    let fmt = "ply\nformat binary_middle_endian 1.0\nend_header\n";
    let e = parse_ply("f.ply", fmt.as_bytes()).unwrap_err();
    assert_eq!(e.at, Location::Line(2));
}

#[test]
fn load_frame_dispatches_by_extension_and_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let pcd = dir.path().join("a.pcd");
    std::fs::write(&pcd, write_pcd(&pts(), PcdData::Binary, Some(5))).unwrap();
    let ply = dir.path().join("b.PLY");
    std::fs::write(&ply, write_ply(&pts(), PlyFormat::Ascii)).unwrap();
    let o = LoadOptions::default();
    assert_eq!(load_frame(&pcd, &o).unwrap().points, pts());
    assert_eq!(load_frame(&pcd, &o).unwrap().timestamp_ns, Some(5));
    assert_eq!(load_frame(&ply, &o).unwrap().points, pts());
    let png = dir.path().join("d.png");
    std::fs::write(&png, b"whatever").unwrap();
    let e = load_frame(&png, &o).unwrap_err();
    assert!(e.rule.contains("needs camera intrinsics"), "{e}");
    let e = load_frame(Path::new("/nonexistent/x.pcd"), &o).unwrap_err();
    assert_eq!(e.file, "/nonexistent/x.pcd");
    assert!(e.rule.starts_with("cannot read"), "{e}");
    let e = load_frame(&dir.path().join("x.txt"), &o).unwrap_err();
    assert!(e.rule.contains("unsupported extension"), "{e}");
}

/// Arbitrary bytes never panic the parsers (a cheap fuzz run on every
/// `cargo test`; `cargo fuzz` can drive the same functions).
mod no_panic {
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn pcd_and_ply_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = sepf_ingest::pcd::parse_pcd("fuzz.pcd", &bytes);
            let _ = sepf_ingest::ply::parse_ply("fuzz.ply", &bytes);
            let _ = sepf_ingest::depth::decode_depth_png("fuzz.png", &bytes);
        }

        #[test]
        fn pcd_header_mutations_never_panic(cut in 0usize..200, byte in any::<u8>()) {
            let mut b = super::PCD_ASCII_SHUFFLED.as_bytes().to_vec();
            let i = cut % b.len();
            b[i] = byte;
            let _ = sepf_ingest::pcd::parse_pcd("fuzz.pcd", &b);
            let _ = sepf_ingest::pcd::parse_pcd("fuzz.pcd", &b[..i]);
        }
    }
}
