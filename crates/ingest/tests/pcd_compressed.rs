//! `DATA binary_compressed` (LZF), as PCL's `savePCDFileBinaryCompressed`
//! and pypcd4 write it: a file written by pypcd4 (committed, so no Python is
//! needed here), files compressed by an independent LZF encoder (the
//! `lzf-rust` crate, a dev-dependency only), and corrupt data refused with
//! the file, the byte and the rule, never a panic.

use sepf_ingest::pcd::{parse_pcd, write_pcd, PcdData};
use sepf_ingest::{IngestError, Location, Vec3};

const FIXTURE: &[u8] = include_bytes!("fixtures/pypcd4_binary_compressed.pcd");

/// The points `fixtures/pypcd4_binary_compressed.py` wrote: a 12 × 8 grid
/// 2 m ahead, every value exact in f32.
fn fixture_points() -> Vec<Vec3> {
    (0..96)
        .map(|i| {
            Vec3::new(
                2.0,
                -1.5 + 0.25 * (i % 12) as f32,
                -1.0 + 0.25 * (i / 12) as f32,
            )
        })
        .collect()
}

#[test]
fn a_pypcd4_binary_compressed_file_reads_back_its_points() {
    let cloud = parse_pcd("pypcd4.pcd", FIXTURE).unwrap();
    assert_eq!(cloud.data, PcdData::BinaryCompressed);
    // Fields `intensity x y z(f8) ring(u16)`: each read from its own block.
    assert_eq!(cloud.points, fixture_points());
    // The file really uses back-references (it is 378 bytes for 2112
    // bytes of fields), so this is not the literal-only path.
    assert!(FIXTURE.len() < 96 * 22 / 4, "{} bytes", FIXTURE.len());
}

#[test]
fn the_writer_round_trips_binary_compressed() {
    let pts = vec![
        Vec3::new(1.0, -2.0, 0.5),
        Vec3::new(f32::NAN, 0.0, 3.25),
        Vec3::new(1e-3, 1e6, -7.0),
    ];
    let bytes = write_pcd(&pts, PcdData::BinaryCompressed, Some(42));
    let c = parse_pcd("w.pcd", &bytes).unwrap();
    assert_eq!(c.data, PcdData::BinaryCompressed);
    assert_eq!(c.timestamp_ns, Some(42));
    assert_eq!(c.points.len(), 3);
    for (a, b) in c.points.iter().zip(&pts) {
        assert_eq!(
            a.to_array().map(f32::to_bits),
            b.to_array().map(f32::to_bits)
        );
    }
    let empty = write_pcd(&[], PcdData::BinaryCompressed, None);
    assert!(parse_pcd("e.pcd", &empty).unwrap().points.is_empty());
}

/// The header of `FIXTURE` and the offset of its data (after `DATA ...\n`).
fn fixture_data_start() -> usize {
    let at = FIXTURE
        .windows(23)
        .position(|w| w == b"DATA binary_compressed\n")
        .unwrap();
    at + 23
}

fn err(bytes: &[u8]) -> IngestError {
    parse_pcd("scan.pcd", bytes).expect_err("must be refused")
}

#[test]
fn corrupt_binary_compressed_data_names_file_byte_and_rule() {
    let start = fixture_data_start();
    let header = &FIXTURE[..start];

    // Cut inside the size words.
    let e = err(&FIXTURE[..start + 5]);
    assert_eq!(e.at, Location::Byte(start as u64), "{e}");
    assert!(e.rule.contains("two u32 sizes"), "{e}");
    assert!(e.to_string().starts_with("scan.pcd: byte "), "{e}");

    // The uncompressed size disagrees with POINTS × record size (96 × 22).
    let mut bad = FIXTURE.to_vec();
    bad[start + 4..start + 8].copy_from_slice(&2000u32.to_le_bytes());
    let e = err(&bad);
    assert_eq!(e.at, Location::Byte(start as u64 + 4), "{e}");
    assert!(
        e.rule
            .contains("uncompressed size 2000 differs from POINTS 96 × 22"),
        "{e}"
    );

    // Truncated compressed data.
    let e = err(&FIXTURE[..FIXTURE.len() - 10]);
    assert!(e.rule.contains("compressed size"), "{e}");
    assert!(e.rule.contains("truncated"), "{e}");

    // A size claim no LZF stream of that length can reach (no allocation).
    let mut huge = header.to_vec();
    huge.extend_from_slice(&1u32.to_le_bytes());
    huge.extend_from_slice(&2112u32.to_le_bytes());
    huge.push(0);
    let e = err(&huge);
    assert!(e.rule.contains("more than LZF makes of 1 bytes"), "{e}");

    // Decoding errors, in a one-point file (12 bytes of fields): at the
    // offending token's byte in the file.
    let one = write_pcd(&[Vec3::ONE], PcdData::BinaryCompressed, None);
    let one_start = one.len() - (8 + 13); // sizes, one literal run of 12
    let stream = |lzf: &[u8]| {
        let mut bytes = one[..one_start].to_vec();
        bytes.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&12u32.to_le_bytes());
        bytes.extend_from_slice(lzf);
        bytes
    };
    assert_eq!(
        parse_pcd("one.pcd", &stream(&one[one_start + 8..]))
            .unwrap()
            .points,
        [Vec3::ONE]
    );
    let data = one_start as u64 + 8;

    let mut literal_then_cut = vec![31u8];
    literal_then_cut.extend_from_slice(&[0; 20]);
    let e = err(&stream(&literal_then_cut));
    assert_eq!(e.at, Location::Byte(data), "{e}");
    assert!(
        e.rule
            .contains("literal run of 32 bytes at byte 0 runs past the end"),
        "{e}"
    );

    // A back-reference before the output's start: 0x20 0x05 = copy 3 bytes
    // from 6 back, with 1 byte written.
    let e = err(&stream(&[0, 7, 0x20, 0x05]));
    assert_eq!(e.at, Location::Byte(data + 2), "{e}");
    assert!(
        e.rule
            .contains("reaches 6 bytes back, before the start of the output"),
        "{e}"
    );

    // A back-reference cut off after its control byte.
    let e = err(&stream(&[0, 7, 0xE0]));
    assert_eq!(e.at, Location::Byte(data + 2), "{e}");
    assert!(e.rule.contains("cut off"), "{e}");

    // Too little output for the size.
    let e = err(&stream(&[0, 7]));
    assert!(
        e.rule
            .contains("ends after 1 bytes of output, the uncompressed size is 12"),
        "{e}"
    );

    // Output past the size: a 32-byte literal run, or a back-reference
    // run of 9 after 4 literal bytes, into 12 bytes.
    let mut run = vec![31u8];
    run.extend_from_slice(&[0; 32]);
    let e = err(&stream(&run));
    assert_eq!(e.at, Location::Byte(data), "{e}");
    assert!(e.rule.contains("past the uncompressed size 12"), "{e}");
    let e = err(&stream(&[3, 1, 2, 3, 4, 0xE0, 0, 0]));
    assert_eq!(e.at, Location::Byte(data + 5), "{e}");
    assert!(e.rule.contains("writes up to byte 13 of the output"), "{e}");
}

mod fuzz {
    use super::*;
    use proptest::prelude::*;

    /// A PCD with fields `ring x y z` (u16, f4, f4, f8) holding `pts`,
    /// its data compressed by `lzf-rust` (not sepf's code).
    fn compressed_pcd(pts: &[(u16, f32, f32, f64)]) -> Vec<u8> {
        let n = pts.len();
        let mut fields = Vec::new();
        for p in pts {
            fields.extend_from_slice(&p.0.to_le_bytes());
        }
        for p in pts {
            fields.extend_from_slice(&p.1.to_le_bytes());
        }
        for p in pts {
            fields.extend_from_slice(&p.2.to_le_bytes());
        }
        for p in pts {
            fields.extend_from_slice(&p.3.to_le_bytes());
        }
        let mut lzf = vec![0u8; lzf_rust::max_compressed_size(fields.len())];
        let len = lzf_rust::compress(&fields, &mut lzf).unwrap();
        lzf.truncate(len);
        let mut out = format!(
            "VERSION 0.7\nFIELDS ring x y z\nSIZE 2 4 4 8\nTYPE U F F F\nCOUNT 1 1 1 1\n\
             WIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA binary_compressed\n"
        )
        .into_bytes();
        out.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
        out.extend_from_slice(&(fields.len() as u32).to_le_bytes());
        out.extend_from_slice(&lzf);
        out
    }

    /// Values that repeat, so the encoder makes back-references.
    fn point() -> impl Strategy<Value = (u16, f32, f32, f64)> {
        (0u16..4, 0i32..8, -4i32..4, -3i32..3)
            .prop_map(|(r, x, y, z)| (r, x as f32 * 0.5, y as f32 * 0.25, z as f64 * 0.125))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn lzf_from_another_encoder_decodes_to_the_points(
            pts in proptest::collection::vec(point(), 1..400)
        ) {
            let bytes = compressed_pcd(&pts);
            let c = parse_pcd("p.pcd", &bytes).unwrap();
            let want: Vec<Vec3> = pts.iter().map(|p| Vec3::new(p.1, p.2, p.3 as f32)).collect();
            prop_assert_eq!(c.points, want);
        }

        #[test]
        fn mutated_compressed_files_never_panic(
            pts in proptest::collection::vec(point(), 1..100),
            edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
            cut in any::<usize>(),
        ) {
            let mut bytes = compressed_pcd(&pts);
            let header = bytes
                .windows(23)
                .position(|w| w == b"DATA binary_compressed\n")
                .unwrap()
                + 23;
            for (at, b) in edits {
                let i = header + at % (bytes.len() - header);
                bytes[i] = b;
            }
            bytes.truncate(header + cut % (bytes.len() - header + 1));
            // Either points or a refusal naming the file; never a panic.
            if let Err(e) = parse_pcd("m.pcd", &bytes) {
                prop_assert_eq!(e.file, "m.pcd");
            }
        }

        #[test]
        fn arbitrary_lzf_streams_never_panic(
            lzf in proptest::collection::vec(any::<u8>(), 0..300),
            n in 0usize..64,
        ) {
            let mut bytes = format!(
                "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS {n}\nDATA binary_compressed\n"
            )
            .into_bytes();
            bytes.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
            bytes.extend_from_slice(&((n * 12) as u32).to_le_bytes());
            bytes.extend_from_slice(&lzf);
            if let Err(e) = parse_pcd("a.pcd", &bytes) {
                prop_assert!(e.rule.starts_with("DATA binary_compressed"), "{}", e);
            }
        }
    }
}
