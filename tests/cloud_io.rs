//! I/O round trips for every format and malformed-file errors that name the
//! file and the place (issue #2).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::Path;

use proptest::prelude::*;
use scantag::cloud::{self, CloudFormat, PointCloud, TriangleMesh};
use scantag::Error;

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("tempdir")
}

fn cloud_with_attrs(n: usize, colors: bool, normals: bool) -> PointCloud {
    let points: Vec<[f32; 3]> = (0..n)
        .map(|i| {
            let t = i as f32;
            [t * 0.37 - 5.0, (t * 1.3).sin() * 1e3, 1e-7 * t]
        })
        .collect();
    PointCloud {
        colors: colors.then(|| {
            (0..n)
                .map(|i| {
                    [
                        (i % 256) as f32 / 255.0,
                        ((i * 7) % 256) as f32 / 255.0,
                        1.0,
                    ]
                })
                .collect()
        }),
        normals: normals.then(|| (0..n).map(|_| [0.0, 0.6, 0.8]).collect()),
        points,
    }
}

fn round_trip(dir: &Path, name: &str, c: &PointCloud, f: CloudFormat) -> PointCloud {
    let p = dir.join(name);
    cloud::write_cloud(&p, c, f).expect("write");
    cloud::read_cloud(&p).expect("read")
}

fn assert_colors_close(a: &PointCloud, b: &PointCloud) {
    let (Some(ca), Some(cb)) = (&a.colors, &b.colors) else {
        assert_eq!(a.colors.is_some(), b.colors.is_some());
        return;
    };
    for (x, y) in ca.iter().zip(cb) {
        for k in 0..3 {
            // Colours are stored as 8-bit: half a step is the bound.
            assert!((x[k] - y[k]).abs() <= 0.5 / 255.0 + 1e-6, "{x:?} vs {y:?}");
        }
    }
}

#[test]
fn ply_and_pcd_round_trip_exactly_with_attributes() {
    let d = tmp();
    for (colors, normals) in [(false, false), (true, false), (false, true), (true, true)] {
        let c = cloud_with_attrs(257, colors, normals);
        for (name, f) in [
            ("a.ply", CloudFormat::PlyAscii),
            ("b.ply", CloudFormat::PlyBinary),
            ("a.pcd", CloudFormat::PcdAscii),
            ("b.pcd", CloudFormat::PcdBinary),
        ] {
            let back = round_trip(d.path(), name, &c, f);
            assert_eq!(back.points, c.points, "{name} points");
            assert_eq!(back.normals, c.normals, "{name} normals");
            assert_colors_close(&back, &c);
        }
    }
}

#[test]
fn meshes_round_trip_in_ply_obj_off() {
    let d = tmp();
    let mesh = cloud::read_mesh(Path::new("tests/data/anny_template.obj")).expect("fixture");
    assert_eq!((mesh.vertices.len(), mesh.faces.len()), (1229, 2454));
    for (name, f) in [
        ("m.ply", CloudFormat::PlyBinary),
        ("m_ascii.ply", CloudFormat::PlyAscii),
        ("m.obj", CloudFormat::Obj),
        ("m.off", CloudFormat::Off),
    ] {
        let p = d.path().join(name);
        cloud::write_mesh(&p, &mesh, f).expect("write");
        let back = cloud::read_mesh(&p).expect("read");
        assert_eq!(back, mesh, "{name}");
    }
    assert!(cloud::write_mesh(&d.path().join("m.pcd"), &mesh, CloudFormat::PcdBinary).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn any_finite_cloud_round_trips(
        pts in prop::collection::vec(prop::array::uniform3(-1e6f32..1e6f32), 0..200),
        fmt in 0usize..4,
    ) {
        let d = tmp();
        let c = PointCloud::from_points(pts);
        let (name, f) = [("x.ply", CloudFormat::PlyAscii), ("x.ply", CloudFormat::PlyBinary),
                         ("x.pcd", CloudFormat::PcdAscii), ("x.pcd", CloudFormat::PcdBinary)][fmt];
        let back = round_trip(d.path(), name, &c, f);
        prop_assert_eq!(back.points, c.points);
    }
}

#[test]
fn ply_double_coordinates_and_unknown_properties_are_read() {
    let d = tmp();
    let p = d.path().join("d.ply");
    let mut bytes = b"ply\nformat binary_little_endian 1.0\ncomment test\nelement vertex 2\nproperty double x\nproperty uchar quality\nproperty double y\nproperty double z\nproperty list uchar float extra\nelement face 1\nproperty list uchar uint vertex_indices\nproperty float weight\nelement camera 1\nproperty float fx\nend_header\n".to_vec();
    for v in [[1.5f64, 2.5, 3.5], [-1.0, 0.25, 1e-3]] {
        bytes.extend(v[0].to_le_bytes());
        bytes.push(9);
        bytes.extend(v[1].to_le_bytes());
        bytes.extend(v[2].to_le_bytes());
        bytes.push(2);
        bytes.extend(1f32.to_le_bytes());
        bytes.extend(2f32.to_le_bytes());
    }
    bytes.push(3);
    for i in [0u32, 1, 1] {
        bytes.extend(i.to_le_bytes());
    }
    bytes.extend(0.5f32.to_le_bytes());
    bytes.extend(500f32.to_le_bytes());
    std::fs::write(&p, &bytes).expect("write");
    let c = cloud::read_cloud(&p).expect("read");
    assert_eq!(c.points, vec![[1.5, 2.5, 3.5], [-1.0, 0.25, 1e-3]]);
    let m = cloud::read_mesh(&p).expect("mesh");
    assert_eq!(m.faces, vec![[0, 1, 1]]);
}

fn expect_parse_error(path: &Path, needle: &str) {
    let err = cloud::read_cloud(path).expect_err("should fail");
    let msg = err.to_string();
    assert!(matches!(err, Error::Parse { .. }), "{msg}");
    assert!(
        msg.contains(&path.display().to_string()),
        "names the file: {msg}"
    );
    assert!(msg.contains(needle), "expected `{needle}` in: {msg}");
}

#[test]
fn malformed_ply_errors_name_file_and_place() {
    let d = tmp();
    let good = cloud_with_attrs(10, true, false);
    let bin = d.path().join("t.ply");
    cloud::write_cloud(&bin, &good, CloudFormat::PlyBinary).expect("write");
    let bytes = std::fs::read(&bin).expect("read");
    // Truncated binary body.
    let trunc = d.path().join("trunc.ply");
    std::fs::write(&trunc, &bytes[..bytes.len() - 7]).expect("w");
    expect_parse_error(&trunc, "byte");
    // Header promises more vertices than the body holds.
    let text = String::from_utf8_lossy(&bytes).replace("element vertex 10", "element vertex 11");
    let mut more = text.as_bytes().to_vec();
    more.truncate(bytes.len());
    let mism = d.path().join("mism.ply");
    std::fs::write(&mism, &more).expect("w");
    expect_parse_error(&mism, "truncated");
    // Ascii: non-numeric field, too few rows, too many values.
    let a = d.path().join("a.ply");
    let head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    std::fs::write(&a, format!("{head}0 0 0\n1 abc 1\n2 2 2\n")).expect("w");
    expect_parse_error(&a, "line 9");
    std::fs::write(&a, format!("{head}0 0 0\n1 1 1\n")).expect("w");
    expect_parse_error(&a, "file ends after 2 of 3");
    std::fs::write(&a, format!("{head}0 0 0\n1 1 1 1\n2 2 2\n")).expect("w");
    expect_parse_error(&a, "line 9");
    // Bad header lines.
    std::fs::write(
        &a,
        "ply\nformat ascii 1.0\nelement vertex many\nend_header\n",
    )
    .expect("w");
    expect_parse_error(&a, "line 3");
    std::fs::write(&a, "plyx\n").expect("w");
    expect_parse_error(&a, "line 1");
    std::fs::write(
        &a,
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n",
    )
    .expect("w");
    expect_parse_error(&a, "end_header");
    // A huge count in the header must not allocate: it is refused.
    std::fs::write(&a, "ply\nformat binary_little_endian 1.0\nelement vertex 2000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0").expect("w");
    expect_parse_error(&a, "only 4 bytes remain");
}

#[test]
fn malformed_pcd_off_obj_errors() {
    let d = tmp();
    let p = d.path().join("x.pcd");
    let head = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n";
    std::fs::write(&p, format!("{head}0 0 0\n1 1 q\n2 2 2\n")).expect("w");
    expect_parse_error(&p, "line 11");
    std::fs::write(&p, format!("{head}0 0 0\n")).expect("w");
    expect_parse_error(&p, "truncated");
    std::fs::write(&p, head.replace("WIDTH 3", "WIDTH 4")).expect("w");
    expect_parse_error(&p, "WIDTH");
    std::fs::write(&p, head.replace("DATA ascii", "DATA binary") + "\0\0\0\0").expect("w");
    expect_parse_error(&p, "truncated");
    let off = d.path().join("x.off");
    std::fs::write(&off, "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n").expect("w");
    let e = cloud::read_mesh(&off).expect_err("bad index").to_string();
    assert!(e.contains("line 6") && e.contains("x.off"), "{e}");
    std::fs::write(&off, "OFF\n3 1 0\n0 0 0\n1 0\n").expect("w");
    assert!(cloud::read_mesh(&off).is_err());
    let obj = d.path().join("x.obj");
    std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").expect("w");
    let e = cloud::read_mesh(&obj).expect_err("bad index").to_string();
    assert!(e.contains("x.obj"), "{e}");
    let missing = d.path().join("nope.ply");
    let e = cloud::read_cloud(&missing).expect_err("missing");
    assert!(matches!(e, Error::Io { .. }) && e.to_string().contains("nope.ply"));
    let e = cloud::read_cloud(&d.path().join("x.xyz")).expect_err("ext");
    assert!(matches!(e, Error::UnsupportedFormat { .. }));
}

#[test]
fn pcd_binary_compressed_is_read() {
    // A PCL-written binary_compressed file of 2 points (x y z), LZF of the
    // column-major data: literal run of all 24 bytes.
    let d = tmp();
    let p = d.path().join("c.pcd");
    let mut raw = Vec::new();
    for v in [1f32, 4.0, 2.0, 5.0, 3.0, 6.0] {
        raw.extend(v.to_le_bytes());
    }
    let mut comp = vec![23u8];
    comp.extend(&raw);
    let mut bytes = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary_compressed\n".to_vec();
    bytes.extend((comp.len() as u32).to_le_bytes());
    bytes.extend((raw.len() as u32).to_le_bytes());
    bytes.extend(&comp);
    std::fs::write(&p, &bytes).expect("w");
    let c = cloud::read_cloud(&p).expect("read");
    assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
}

#[test]
fn surface_sampling_is_area_weighted_and_seeded() {
    // Two triangles: areas 1/2 and 3/2 (ratio 1:3).
    let mesh = TriangleMesh {
        vertices: vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [10.0, 0.0, 0.0],
            [13.0, 0.0, 0.0],
            [10.0, 1.0, 0.0],
        ],
        faces: vec![[0, 1, 2], [3, 4, 5]],
    };
    let n = 40_000;
    let s = cloud::sample_surface(&mesh, n, 42).expect("sample");
    assert_eq!(s, cloud::sample_surface(&mesh, n, 42).expect("again"));
    let on_big = s.points.iter().filter(|p| p[0] >= 10.0).count() as f64 / n as f64;
    // Binomial std at p=0.75, n=40k is 0.0022; 5 sigma.
    assert!((on_big - 0.75).abs() < 0.011, "{on_big}");
    // Uniform inside a triangle: mean of the small triangle is its centroid (1/3, 1/3).
    let small: Vec<_> = s.points.iter().filter(|p| p[0] < 10.0).collect();
    let mx = small.iter().map(|p| p[0] as f64).sum::<f64>() / small.len() as f64;
    let my = small.iter().map(|p| p[1] as f64).sum::<f64>() / small.len() as f64;
    assert!(
        (mx - 1.0 / 3.0).abs() < 0.01 && (my - 1.0 / 3.0).abs() < 0.01,
        "{mx} {my}"
    );
    for p in &s.points {
        assert!(p[1] >= 0.0 && p[2] == 0.0);
    }
    assert!(cloud::sample_surface(&TriangleMesh::default(), 5, 0).is_err());
}
