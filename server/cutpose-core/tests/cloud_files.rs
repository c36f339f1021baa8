//! The PLY and PCD readers on files written by the reference writers (`plyfile`,
//! `pypcd4`; `tests/fixtures/cloud/reference_writers.py`, checked by scripts/test), and
//! the same files spoiled: cut short, miscounted, stripped of a field.

use std::path::PathBuf;

use cutpose_core::cloud::{CloudFileError, CloudFormat, PointXyzRgb, read_cloud, sniff};

fn fixture(name: &str) -> Vec<u8> {
    let path: PathBuf = [env!("CARGO_MANIFEST_DIR"), "tests", "fixtures", "cloud", name].iter().collect();
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn expected() -> Vec<PointXyzRgb> {
    let v: serde_json::Value = serde_json::from_slice(&fixture("expected.json")).expect("expected.json");
    let triple = |p: &serde_json::Value, k: usize| p[k].as_f64().expect("number");
    v["xyz"]
        .as_array()
        .expect("xyz")
        .iter()
        .zip(v["rgb"].as_array().expect("rgb"))
        .map(|(p, c)| {
            PointXyzRgb::new(
                [triple(p, 0) as f32, triple(p, 1) as f32, triple(p, 2) as f32],
                [triple(c, 0) as u8, triple(c, 1) as u8, triple(c, 2) as u8],
            )
        })
        .collect()
}

fn assert_same(name: &str, got: &[PointXyzRgb]) {
    let want = expected();
    assert_eq!(got.len(), want.len(), "{name}");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g.rgb, w.rgb, "{name} point {i}");
        for k in 0..3 {
            // Ascii PCD prints 10 decimals; everything else is exact to f32.
            let tol = 1e-9 + 1e-7 * w.xyz_m[k].abs();
            assert!(
                (g.xyz_m[k] - w.xyz_m[k]).abs() <= tol,
                "{name} point {i}: {:?} vs {:?}",
                g.xyz_m,
                w.xyz_m
            );
        }
    }
}

#[test]
fn files_of_the_reference_writers_round_trip() {
    for (name, format) in [
        ("ascii.ply", CloudFormat::Ply),
        ("binary_le.ply", CloudFormat::Ply),
        ("ascii.pcd", CloudFormat::Pcd),
        ("binary.pcd", CloudFormat::Pcd),
    ] {
        let bytes = fixture(name);
        assert_eq!(sniff(&bytes), Some(format), "{name}");
        assert_same(name, &read_cloud(&bytes, 1000).expect(name));
    }
}

fn header_end(bytes: &[u8], marker: &str) -> usize {
    let text = String::from_utf8_lossy(bytes);
    let at = text.find(marker).expect("marker");
    at + text[at..].find('\n').expect("newline") + 1
}

#[test]
fn spoiled_reference_files_are_refused() {
    let binary_ply = fixture("binary_le.ply");
    let cut = &binary_ply[..header_end(&binary_ply, "end_header") + 40];
    assert!(matches!(read_cloud(cut, 1000), Err(CloudFileError::Truncated(CloudFormat::Ply, _))));
    let ascii_ply = String::from_utf8(fixture("ascii.ply")).expect("text");
    let huge = ascii_ply.replace("element vertex 12", "element vertex 1000000000000");
    assert!(matches!(read_cloud(huge.as_bytes(), usize::MAX), Err(CloudFileError::Truncated(..))));
    let no_green = ascii_ply.replace("property uchar green\n", "");
    assert!(read_cloud(no_green.as_bytes(), 1000).is_err());

    let binary_pcd = fixture("binary.pcd");
    let end = header_end(&binary_pcd, "DATA");
    assert!(matches!(
        read_cloud(&binary_pcd[..end + 17], 1000),
        Err(CloudFileError::Truncated(CloudFormat::Pcd, _))
    ));
    let mut miscounted =
        String::from_utf8_lossy(&binary_pcd[..end]).replace("WIDTH 12", "WIDTH 11").into_bytes();
    miscounted.extend_from_slice(&binary_pcd[end..]);
    assert!(matches!(read_cloud(&miscounted, 1000), Err(CloudFileError::CountMismatch(..))));
    let ascii_pcd = String::from_utf8(fixture("ascii.pcd")).expect("text");
    let huge =
        ascii_pcd.replace("WIDTH 12", "WIDTH 1000000000000").replace("POINTS 12", "POINTS 1000000000000");
    assert!(matches!(read_cloud(huge.as_bytes(), usize::MAX), Err(CloudFileError::Truncated(..))));
    let no_z = ascii_pcd.replace("FIELDS x y z r g b", "FIELDS x y q r g b");
    assert!(matches!(read_cloud(no_z.as_bytes(), 1000), Err(CloudFileError::MissingField(..))));
    assert!(matches!(read_cloud(b"\x89PNG\r\n", 1000), Err(CloudFileError::UnknownFormat)));
}
