//! PointCloud2 conversion: property tests (round trip with random
//! point_step, field offsets, row padding, byte order) and the refusals.

use proptest::prelude::*;
use sepf_ingest::pointcloud2::{
    datatype, pointcloud2_to_points, points_to_pointcloud2, NonFinite, PointField,
};
use sepf_ingest::{Location, Vec3};

fn finite_point() -> impl Strategy<Value = Vec3> {
    (-1e4f32..1e4, -1e4f32..1e4, -1e4f32..1e4).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

/// Random layouts: point_step 12..64, x/y/z at distinct non-overlapping
/// offsets (any order), width dividing the count, row padding 0..16.
fn layout() -> impl Strategy<Value = (u32, [u32; 3], u32, bool, u32)> {
    (
        12u32..64,
        any::<bool>(),
        0u32..16,
        1u32..6,
        any::<[u8; 3]>(),
        0u32..3,
    )
        .prop_map(|(step, be, pad, width, seeds, order)| {
            // Three 4-byte slots in [0, step): pick slots then permute.
            let slots = step / 4;
            let mut picks: Vec<u32> = Vec::new();
            for s in seeds {
                let mut k = u32::from(s) % slots;
                while picks.contains(&k) {
                    k = (k + 1) % slots;
                }
                picks.push(k);
            }
            picks.rotate_left(order as usize);
            // Offsets need not be 4-aligned in PointCloud2: shift by a byte
            // when there is room.
            let shift = u32::from(step % 4 != 0 && picks.iter().all(|&k| k * 4 + 5 <= step));
            let offsets = [
                picks[0] * 4 + shift,
                picks[1] * 4 + shift,
                picks[2] * 4 + shift,
            ];
            (step, offsets, pad, be, width)
        })
}

proptest! {
    #[test]
    fn round_trip_any_layout(
        rows in proptest::collection::vec(proptest::collection::vec(finite_point(), 5), 1..6),
        (step, offsets, pad, be, width) in layout(),
    ) {
        let points: Vec<Vec3> = rows.into_iter().flatten().take(5 * width as usize).collect();
        let n = points.len() - points.len() % width as usize;
        let points = &points[..n];
        let (layout, data) = points_to_pointcloud2(points, width, offsets, step, pad, be);
        prop_assert_eq!(layout.row_step, width * step + pad);
        let back = pointcloud2_to_points("pc2", &layout, &data, NonFinite::Keep).unwrap();
        prop_assert_eq!(&back[..], points);
        let dropped = pointcloud2_to_points("pc2", &layout, &data, NonFinite::Drop).unwrap();
        prop_assert_eq!(&dropped[..], points);
    }

    #[test]
    fn nan_points_kept_in_place_or_dropped(
        mask in proptest::collection::vec(any::<bool>(), 1..40),
        be in any::<bool>(),
    ) {
        let points: Vec<Vec3> = mask
            .iter()
            .enumerate()
            .map(|(i, &bad)| if bad { Vec3::new(f32::NAN, 0.0, i as f32) } else { Vec3::splat(i as f32) })
            .collect();
        let (layout, data) = points_to_pointcloud2(&points, 1, [0, 4, 8], 16, 0, be);
        prop_assert_eq!(layout.is_dense, !mask.contains(&true));
        let kept = pointcloud2_to_points("pc2", &layout, &data, NonFinite::Keep).unwrap();
        prop_assert_eq!(kept.len(), points.len());
        for (k, &bad) in kept.iter().zip(&mask) {
            prop_assert_eq!(k.is_finite(), !bad);
        }
        let dropped = pointcloud2_to_points("pc2", &layout, &data, NonFinite::Drop).unwrap();
        let expected: Vec<Vec3> = points.iter().copied().filter(|p| p.is_finite()).collect();
        prop_assert_eq!(dropped, expected);
    }

    #[test]
    fn arbitrary_layouts_never_panic(
        step in 0u32..40, row_step in 0u32..200, width in 0u32..8, height in 0u32..8,
        ox in 0u32..48, oy in 0u32..48, oz in 0u32..48, dt in 0u8..10, be in any::<bool>(),
        data in proptest::collection::vec(any::<u8>(), 0..300),
    ) {
        let mut layout = points_to_pointcloud2(&[], 1, [0, 4, 8], 12, 0, be).0;
        layout.point_step = step;
        layout.row_step = row_step;
        layout.width = width;
        layout.height = height;
        for (f, o) in layout.fields.iter_mut().zip([ox, oy, oz]) {
            f.offset = o;
            f.datatype = dt;
        }
        let _ = pointcloud2_to_points("fuzz", &layout, &data, NonFinite::Keep);
    }
}

#[test]
fn float64_fields_and_extra_fields() {
    // x f64 at 0, intensity f32 at 8, y f32 at 12, z f64 at 16; step 24.
    let mut data = Vec::new();
    for p in [Vec3::new(1.5, -2.0, 3.25), Vec3::new(0.0, 4.0, -1.0)] {
        data.extend_from_slice(&f64::from(p.x).to_be_bytes());
        data.extend_from_slice(&99.0f32.to_be_bytes());
        data.extend_from_slice(&p.y.to_be_bytes());
        data.extend_from_slice(&f64::from(p.z).to_be_bytes());
    }
    let field = |name: &str, offset, datatype| PointField {
        name: name.into(),
        offset,
        datatype,
        count: 1,
    };
    let (mut layout, _) = points_to_pointcloud2(&[], 1, [0, 4, 8], 12, 0, true);
    layout.fields = vec![
        field("x", 0, datatype::FLOAT64),
        field("intensity", 8, datatype::FLOAT32),
        field("y", 12, datatype::FLOAT32),
        field("z", 16, datatype::FLOAT64),
    ];
    layout.point_step = 24;
    layout.row_step = 48;
    layout.width = 2;
    layout.height = 1;
    let pts = pointcloud2_to_points("bag:/points", &layout, &data, NonFinite::Keep).unwrap();
    assert_eq!(
        pts,
        vec![Vec3::new(1.5, -2.0, 3.25), Vec3::new(0.0, 4.0, -1.0)]
    );
}

#[test]
fn refusals_name_the_rule() {
    let pts = [Vec3::ONE, Vec3::ZERO];
    let (layout, data) = points_to_pointcloud2(&pts, 2, [0, 4, 8], 16, 0, false);
    let e = pointcloud2_to_points("t", &layout, &data[..20], NonFinite::Keep).unwrap_err();
    assert_eq!(e.at, Location::Byte(20));
    assert!(e.rule.contains("needs 32"), "{e}");

    let mut bad = layout.clone();
    bad.fields[2].datatype = datatype::UINT16;
    let e = pointcloud2_to_points("t", &bad, &data, NonFinite::Keep).unwrap_err();
    assert!(e.rule.contains("\"z\" has datatype 4"), "{e}");

    let mut bad = layout.clone();
    bad.fields[1].offset = 14;
    let e = pointcloud2_to_points("t", &bad, &data, NonFinite::Keep).unwrap_err();
    assert!(e.rule.contains("ends beyond point_step 16"), "{e}");

    let mut bad = layout.clone();
    bad.row_step = 31;
    let e = pointcloud2_to_points("t", &bad, &data, NonFinite::Keep).unwrap_err();
    assert!(e.rule.contains("row_step 31"), "{e}");

    let mut bad = layout.clone();
    bad.fields.remove(0);
    let e = pointcloud2_to_points("t", &bad, &data, NonFinite::Keep).unwrap_err();
    assert!(e.rule.contains("no field \"x\""), "{e}");

    let mut bad = layout;
    bad.fields[0].count = 3;
    let e = pointcloud2_to_points("t", &bad, &data, NonFinite::Keep).unwrap_err();
    assert!(e.rule.contains("count 3"), "{e}");
}
