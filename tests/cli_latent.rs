//! The latent commands through the binary (#12 item 6): the interpolation
//! grid's rows, columns and corners against the strips `interpolate` makes
//! one group at a time, with the shipped model.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::Path;
use std::process::Command;

use scantag::cloud::read_cloud;

fn run(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_scantag"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "scantag {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().unwrap_or("null")).unwrap()
}

fn points(p: &Path) -> Vec<[f32; 3]> {
    read_cloud(p).unwrap().points
}

fn max_diff(a: &[[f32; 3]], b: &[[f32; 3]]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .flat_map(|(u, v)| (0..3).map(move |k| (u[k] - v[k]).abs()))
        .fold(0.0, f32::max)
}

#[test]
fn the_grid_is_the_z_i_strip_down_and_the_z_e_strip_across() {
    let d = tempfile::tempdir().unwrap();
    let p = |n: &str| d.path().join(n).to_string_lossy().to_string();
    for (name, phen, seed) in [
        ("a.obj", "0.2,0.5,0.5,0.4,0.5,0.5", "11"),
        ("b.obj", "0.9,0.9,0.8,0.9,0.9,0.5", "12"),
    ] {
        run(&["body", &p(name), "--phenotype", phen, "--pose-seed", seed]);
    }
    let common = |out: &str| {
        vec![
            "interpolate".to_string(),
            "--model".into(),
            "models/small-bodies".into(),
            "--sample-surface".into(),
            "2048".into(),
            "--from".into(),
            p("a.obj"),
            "--to".into(),
            p("b.obj"),
            "--steps".into(),
            "3".into(),
            "--out".into(),
            p(out),
        ]
    };
    let mut g = common("grid");
    g.extend(["--grid".into(), "--png".into(), p("grid.png")]);
    let v = run(&g.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(
        (v["rows"].as_u64(), v["columns"].as_u64()),
        (Some(3), Some(3))
    );
    for group in ["e", "i"] {
        let mut s = common(group);
        s.extend(["--group".into(), group.into()]);
        run(&s.iter().map(String::as_str).collect::<Vec<_>>());
    }
    // Row 0 moves z_E alone; column 0 moves z_I alone (z_R stays A's in both).
    for k in 0..3 {
        let across = points(&d.path().join(format!("grid/grid-00-{k:02}.ply")));
        let strip_e = points(&d.path().join(format!("e/step-{k:02}.ply")));
        assert!(max_diff(&across, &strip_e) < 1e-5, "row 0, column {k}");
        let down = points(&d.path().join(format!("grid/grid-{k:02}-00.ply")));
        let strip_i = points(&d.path().join(format!("i/step-{k:02}.ply")));
        assert!(max_diff(&down, &strip_i) < 1e-5, "row {k}, column 0");
    }
    // Moving either code changes the decoded shape.
    let corner = points(&d.path().join("grid/grid-02-02.ply"));
    let start = points(&d.path().join("grid/grid-00-00.ply"));
    assert!(max_diff(&corner, &start) > 1e-2);
    let png = std::fs::read(d.path().join("grid.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // --grid and --group are exclusive.
    let mut bad = common("bad");
    bad.extend(["--grid".into(), "--group".into(), "r".into()]);
    let out = Command::new(env!("CARGO_BIN_EXE_scantag"))
        .args(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--grid"));
}
