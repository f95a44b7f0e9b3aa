//! The gallery commands end to end through the binary (issue #6): a model
//! folder, a gallery built from a folder of clouds and from a recording,
//! queries that find an entry's own file at distance 0, add/remove/stats.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::process::Command;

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
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn build_query_add_remove_stats() {
    let d = tempfile::tempdir().unwrap();
    let p = |n: &str| d.path().join(n).to_string_lossy().to_string();
    run(&["model", "init", "--out", &p("model"), "--points", "256"]);
    std::fs::create_dir(d.path().join("shapes")).unwrap();
    for (i, seed) in ["1", "2", "3"].iter().enumerate() {
        let phen = [
            "0.1,0.8,0.5,0.5,0.2,0.5",
            "0.9,0.8,0.9,0.9,0.8,0.1",
            "0.5,0.5,0.1,0.1,0.5,0.9",
        ][i];
        run(&[
            "body",
            &p(&format!("shapes/b{i}.obj")),
            "--phenotype",
            phen,
            "--pose-seed",
            seed,
        ]);
    }
    let g = p("g.gallery");
    assert_eq!(
        run(&[
            "gallery",
            "build",
            "--model",
            &p("model"),
            "--from",
            &p("shapes"),
            "--out",
            &g
        ])["entries"],
        3
    );
    for space in ["pose", "shape", "full", "ae"] {
        let q = run(&[
            "gallery",
            "query",
            &g,
            &p("shapes/b1.obj"),
            "--model",
            &p("model"),
            "--space",
            space,
            "-k",
            "3",
        ]);
        let m = q["matches"].as_array().unwrap();
        assert_eq!(m.len(), 3);
        assert_eq!(
            m[0]["id"], "b1",
            "{space}: an entry's own file is its nearest neighbour"
        );
        assert!(m[0]["distance"].as_f64().unwrap() < 1e-6);
        assert!(m[1]["distance"].as_f64().unwrap() >= m[0]["distance"].as_f64().unwrap());
    }
    run(&[
        "body",
        &p("extra.obj"),
        "--phenotype",
        "0.3,0.3,0.3,0.3,0.3,0.3",
    ]);
    assert_eq!(
        run(&[
            "gallery",
            "add",
            &g,
            &p("extra.obj"),
            "--model",
            &p("model"),
            "--label",
            "x"
        ])["entries"],
        4
    );
    assert_eq!(run(&["gallery", "remove", &g, "b0"])["entries"], 3);
    let s = run(&["gallery", "stats", &g]);
    assert_eq!(
        (s["entries"].as_u64(), s["labels"].as_u64()),
        (Some(3), Some(3))
    );
    // From the shipped recording: labels come from the ground truth.
    let r = p("r.gallery");
    let rec = concat!(env!("CARGO_MANIFEST_DIR"), "/recordings/front-3people.mcap");
    assert_eq!(
        run(&[
            "gallery",
            "build",
            "--model",
            &p("model"),
            "--from",
            rec,
            "--out",
            &r,
            "--limit",
            "30"
        ])["entries"],
        30
    );
    assert_eq!(
        run(&["gallery", "stats", &r])["labels"],
        1,
        "the first 30 frames are person-0"
    );
    // Errors: unknown id, damaged file, wrong space.
    let out = Command::new(env!("CARGO_BIN_EXE_scantag"))
        .args(["gallery", "remove", &g, "nope"])
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("nope"));
    std::fs::write(&g, b"STAGGALLjunk").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_scantag"))
        .args(["gallery", "stats", &g])
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("g.gallery"));
}

/// Enrolling "as `scantag run` encodes its frames" (`--pipeline`) takes
/// z_E from the pipeline's pose model: without `--pose-model` naming it the
/// build is refused, saying what to pass; with it, the build reproduces the
/// shipped gallery of `recordings/make.sh` byte for byte.
#[test]
fn a_pipeline_with_a_pose_model_enrols_only_with_it() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("g.gallery");
    let build = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_scantag"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args(["gallery", "build", "--model", "models/small-views-sw30"])
            .args(["--from", "recordings/enrol-3people.mcap"])
            .args(["--pipeline", "pipelines/replay.toml"])
            .args(["--out", out.to_str().unwrap()])
            .args(extra)
            .output()
            .unwrap()
    };
    let refused = build(&[]);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("--pose-model ./models/small-bodies"), "{err}");
    assert!(!out.exists(), "nothing written when refused");
    let o = build(&["--pose-model", "models/small-bodies"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("recordings/3people-enrolled.gallery");
    assert_eq!(
        std::fs::read(&out).unwrap(),
        std::fs::read(shipped).unwrap()
    );
}

/// Both shipped galleries record the encoder of the pipelines that query
/// them (which `scantag run` checks against its own, probe codes and all:
/// tests/hostile_input.rs), so a gallery rebuilt with another model, or a
/// pipeline edited to another, is refused rather than answered.
#[test]
fn the_shipped_galleries_name_their_encoders() {
    for g in [
        "recordings/3people-enrolled.gallery",
        "recordings/ten-enrolled.gallery",
    ] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(g);
        let s = run(&["gallery", "stats", path.to_str().unwrap()]);
        assert_eq!(s["model"], "small-views-sw30", "{g}: {s}");
        assert_eq!(s["pose_model"], "small-bodies", "{g}: {s}");
    }
}
