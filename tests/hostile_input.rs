//! Hostile files (#14): every reproduction of the issue as a regression,
//! answered by a clear error, never a panic, an abort or unbounded memory.
//! Library calls check the message; the CLI cases run the real binary under
//! `prlimit --as` (1 GiB of address space), where an oversized reservation
//! would abort (exit 134) instead of failing cleanly (exit 1).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use scantag::cloud::{self, pcd, ply};
use scantag::gallery::{store, Dims, Entry, Gallery};
use scantag::model::Codes;
use scantag::recording::reader::{inspect, ReplaySource};
use scantag::sensor::Source;

const BIN: &str = env!("CARGO_BIN_EXE_scantag");
/// Address-space cap for the CLI runs. The binary maps ~250 MB of code and
/// libraries at start, so 1 GiB leaves well under 1 GiB for any allocation.
const CAP_BYTES: u64 = 1 << 30;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `scantag ARGS` with its address space capped.
fn capped(args: &[&str]) -> Output {
    Command::new("prlimit")
        .arg(format!("--as={CAP_BYTES}"))
        .arg("--")
        .arg(BIN)
        .args(args)
        .output()
        .expect("prlimit (util-linux) runs")
}

/// Exit 1 with `needle` in the error: a clean failure, not a panic (101),
/// an abort (134) or a kill.
fn assert_clean_error(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {err}");
    assert!(err.contains(needle), "stderr lacks `{needle}`: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

const PLY_2_31_VERTICES: &[u8] =
    b"ply\nformat binary_little_endian 1.0\nelement vertex 2147483648\nend_header\n";

#[test]
fn issue_14_1_ply_vertex_count_without_properties_allocates_nothing() {
    let e = ply::parse_cloud(Path::new("z.ply"), PLY_2_31_VERTICES).unwrap_err();
    assert!(e.to_string().contains("no properties"), "{e}");
    // A vertex element without x/y/z is refused before anything is reserved.
    let no_xyz = b"ply\nformat binary_little_endian 1.0\nelement vertex 2147483648\nproperty float a\nend_header\n";
    let e = ply::parse_cloud(Path::new("a.ply"), no_xyz).unwrap_err();
    assert!(e.to_string().contains("lacks one of x, y, z"), "{e}");
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "z.ply", PLY_2_31_VERTICES);
    assert_clean_error(&capped(&["info", p.to_str().unwrap()]), "no properties");
}

#[test]
fn issue_14_4_ply_elements_without_properties_do_not_loop() {
    let mut h = String::from("ply\nformat binary_little_endian 1.0\n");
    for _ in 0..4 {
        h.push_str("element foo 2147483648\n");
    }
    h.push_str(
        "element vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
    );
    let mut b = h.into_bytes();
    b.extend_from_slice(&[0u8; 12]);
    let t0 = std::time::Instant::now();
    let e = ply::parse_cloud(Path::new("foo.ply"), &b).unwrap_err();
    assert!(
        e.to_string()
            .contains("`foo` declares 2147483648 rows but no properties"),
        "{e}"
    );
    // The old loop took ~5 s per element; refusing the header takes nothing.
    assert!(t0.elapsed().as_secs_f64() < 1.0);
    // Zero-row elements without properties stay legal.
    let ok = b"ply\nformat ascii 1.0\nelement foo 0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n";
    assert_eq!(
        ply::parse_cloud(Path::new("ok.ply"), ok).unwrap().points,
        [[1.0, 2.0, 3.0]]
    );
}

fn pcd_header(fields: &str, size: &str, ty: &str, count: &str, n: usize, data: &str) -> Vec<u8> {
    format!(
        "VERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {ty}\nCOUNT {count}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )
    .into_bytes()
}

#[test]
fn issue_14_7_pcd_files_that_panicked_are_errors() {
    // COUNT 0 0 0: zero-width rows used to index past a slice.
    let mut b = pcd_header("x y z", "4 4 4", "F F F", "0 0 0", 2, "binary");
    b.extend_from_slice(&[0u8; 24]);
    let e = pcd::parse_cloud(Path::new("c0.pcd"), &b).unwrap_err();
    assert!(e.to_string().contains("COUNT 0"), "{e}");
    // A one-byte rgb: the colour read ran past the row.
    for data in ["binary", "binary_compressed"] {
        let mut b = pcd_header("x y z rgb", "4 4 4 1", "F F F U", "1 1 1 1", 2, data);
        b.extend_from_slice(&[0u8; 26]);
        let e = pcd::parse_cloud(Path::new("rgb1.pcd"), &b).unwrap_err();
        assert!(e.to_string().contains("SIZE 1"), "{data}: {e}");
    }
    // A COUNT far beyond the file is refused before `vals` is allocated.
    let b = pcd_header("x y z", "4 4 4", "F F F", "1 1 1000000000000", 1, "ascii");
    let e = pcd::parse_cloud(Path::new("wide.pcd"), &b).unwrap_err();
    assert!(e.to_string().contains("cannot fit"), "{e}");
}

#[test]
fn issue_14_7_pcd_compressed_header_cannot_reserve_4_gib() {
    // 2^28 points × 16 bytes = 4 GiB uncompressed, from 8 compressed bytes.
    let n = 1usize << 28;
    let mut b = pcd_header(
        "x y z rgb",
        "4 4 4 4",
        "F F F U",
        "1 1 1 1",
        n,
        "binary_compressed",
    );
    b.extend_from_slice(&8u32.to_le_bytes());
    b.extend_from_slice(&((n * 16) as u32).to_le_bytes());
    b.extend_from_slice(&[0u8; 8]);
    assert!(b.len() < 300);
    let e = pcd::parse_cloud(Path::new("big.pcd"), &b).unwrap_err();
    assert!(
        e.to_string().contains("uncompressed size") || e.to_string().contains("cannot expand"),
        "{e}"
    );
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "big.pcd", &b);
    assert_clean_error(&capped(&["info", p.to_str().unwrap()]), "big.pcd");
}

#[test]
fn issue_14_7_pcl_ascii_rgb_as_uint32_reads_the_right_colours() {
    // PCL's writeASCII prints a TYPE F `rgb` as the decimal of its uint32
    // bits; PointXYZRGB packs alpha 255 above r, g, b.
    let packed = |r: u32, g: u32, b: u32| (255u32 << 24) | (r << 16) | (g << 8) | b;
    let mut body = pcd_header("x y z rgb", "4 4 4 4", "F F F F", "1 1 1 1", 3, "ascii");
    body.extend_from_slice(
        format!(
            "0 0 0 {}\n1 0 0 {}\n0 1 0 {}\n",
            packed(255, 128, 0),
            packed(0, 0, 255),
            (10u32 << 16) | (20 << 8) | 30 // no alpha, as older PCL wrote it
        )
        .as_bytes(),
    );
    let c = pcd::parse_cloud(Path::new("pcl.pcd"), &body).unwrap();
    let want = [[255.0, 128.0, 0.0], [0.0, 0.0, 255.0], [10.0, 20.0, 30.0]];
    let got = c.colors.unwrap();
    for (g, w) in got.iter().zip(want) {
        for k in 0..3 {
            assert!((g[k] * 255.0 - w[k]).abs() < 1e-3, "{got:?}");
        }
    }
    // The float form (Open3D, and our own writer) still reads.
    let f = f32::from_bits((1u32 << 16) | (2 << 8) | 3);
    let mut body = pcd_header("x y z rgb", "4 4 4 4", "F F F F", "1 1 1 1", 1, "ascii");
    body.extend_from_slice(format!("0 0 0 {f:e}\n").as_bytes());
    let c = pcd::parse_cloud(Path::new("o3d.pcd"), &body).unwrap();
    let rgb = c.colors.unwrap()[0].map(|v| (v * 255.0).round());
    assert_eq!(rgb, [1.0, 2.0, 3.0]);
}

#[test]
fn issue_14_5_obj_material_libraries_are_never_opened() {
    let d = tempfile::tempdir().unwrap();
    let obj = b"mtllib /dev/zero\nmtllib ../../../../etc/passwd\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl x\nf 1 2 3\n";
    let p = write(d.path(), "m.obj", obj);
    let mesh = cloud::read_mesh(&p).unwrap();
    assert_eq!((mesh.vertices.len(), mesh.faces.len()), (3, 1));
    let out = capped(&["info", p.to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn issue_14_fuzz_obj_normal_index_past_the_end_is_an_error_not_a_panic() {
    // Found by tests/fuzz_parsers.rs: tobj 4.0.5 panicked on `3/1/-3`.
    let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/-3\nf 1/99/99 2 3\n";
    let mesh = cloud::obj::parse_mesh(Path::new("n.obj"), obj).unwrap();
    assert_eq!(mesh.faces, [[0, 1, 2], [0, 1, 2]]);
    let bad = b"v 0 0 0\nf 1 2 3\n";
    assert!(cloud::obj::parse_mesh(Path::new("b.obj"), bad).is_err());
}

#[test]
fn devices_are_not_read_as_files() {
    for f in ["/dev/zero", "/dev/urandom"] {
        let e = cloud::io::read_input(Path::new(f), 1 << 20).unwrap_err();
        assert!(e.to_string().contains("device"), "{e}");
    }
}

/// `scantag run PIPELINE` from the repository root (the shipped
/// pipelines' paths are relative to it).
fn scantag_run(pipeline: &Path) -> Output {
    Command::new(BIN)
        .current_dir(root())
        .arg("run")
        .arg(pipeline)
        .output()
        .unwrap()
}

/// Offset of the first top-level record with `opcode`, walking the MCAP
/// framing (opcode u8, length u64) from after the magic.
fn first_record_of(b: &[u8], opcode: u8) -> usize {
    let mut pos = mcap::MAGIC.len();
    loop {
        if b[pos] == opcode {
            return pos;
        }
        let len = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().unwrap()) as usize;
        pos += 9 + len;
    }
}

fn recording() -> Vec<u8> {
    std::fs::read(root().join("recordings/front-3people.mcap")).unwrap()
}

fn frames_of(path: &Path) -> (usize, Option<String>) {
    let mut src = ReplaySource::open(path, false).unwrap();
    let mut n = 0;
    loop {
        match src.next_frame() {
            Ok(Some(_)) => n += 1,
            Ok(None) => return (n, None),
            Err(e) => return (n, Some(e.to_string())),
        }
    }
}

#[test]
fn issue_14_6_flipped_bits_in_a_recording_are_damage_not_an_abort() {
    let clean = recording();
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "clean.mcap", &clean);
    let (all, err) = frames_of(&p);
    assert!(err.is_none() && all > 100, "{all} {err:?}");
    assert!(inspect(&p).unwrap().damage.is_none());
    // Five single-bit flips, each in a different chunk's compressed bytes
    // (the body of the file is chunk data), each its own file.
    for (i, frac) in [0.15, 0.3, 0.5, 0.7, 0.85].into_iter().enumerate() {
        let mut b = clean.clone();
        let at = (b.len() as f64 * frac) as usize;
        b[at] ^= 1 << (i % 8);
        let p = write(d.path(), &format!("flip{i}.mcap"), &b);
        let info = inspect(&p).unwrap();
        let damage = info.damage.clone().unwrap_or_default();
        assert!(info.data_lost, "flip at {at} not reported: {info:?}");
        assert!(
            damage.contains("CRC") || damage.contains("zstd"),
            "{damage}"
        );
        // The damaged chunk is lost, the others replay; the end says why.
        let (n, err) = frames_of(&p);
        assert!(n > 0 && n < all, "flip at {at}: {n} of {all} frames");
        assert!(err.unwrap_or_default().contains("damaged"));
        let out = capped(&["inspect", p.to_str().unwrap()]);
        assert_clean_error(&out, "damaged record");
    }
    // A record length claiming exabytes (the old 2.9 EB allocation) stops
    // the walk there, with the frames before it kept.
    let mut b = clean.clone();
    let first_chunk = first_record_of(&b, 0x06);
    b[first_chunk + 8] = 0x28; // the top byte of its u64 length
    let p = write(d.path(), "len.mcap", &b);
    let info = inspect(&p).unwrap();
    assert!(info.data_lost, "{info:?}");
    assert_clean_error(&capped(&["inspect", p.to_str().unwrap()]), "claims");
    // A string length claiming 1 GiB inside an intact record (the mcap
    // crate's parser reserved it before checking; found by the fuzzer under
    // the memory cap): the record is skipped as damage.
    let mut body = vec![1u8, 0, 0, 0];
    body.extend_from_slice(&0x3fff_ffffu32.to_le_bytes());
    body.extend_from_slice(b"abcd");
    let mut b = mcap::MAGIC.to_vec();
    b.push(0x04);
    b.extend_from_slice(&(body.len() as u64).to_le_bytes());
    b.extend_from_slice(&body);
    b.extend_from_slice(mcap::MAGIC);
    let p = write(d.path(), "string.mcap", &b);
    assert_clean_error(
        &capped(&["inspect", p.to_str().unwrap()]),
        "1073741823 bytes claimed",
    );
    // A gallery handed to `inspect` is named as one, with the command that
    // reads it; any other non-MCAP file is only "not an MCAP file".
    let gallery = format!(
        "{}/recordings/3people-enrolled.gallery",
        env!("CARGO_MANIFEST_DIR")
    );
    assert_clean_error(&capped(&["inspect", &gallery]), "scantag gallery stats");
    let p = write(d.path(), "text.mcap", b"hello, not a recording\n");
    let out = capped(&["inspect", p.to_str().unwrap()]);
    assert_clean_error(&out, "not an MCAP file");
    assert!(!String::from_utf8_lossy(&out.stderr).contains("gallery"));
    // A truncated file keeps its prefix.
    let p = write(d.path(), "cut.mcap", &clean[..clean.len() / 2]);
    let (n, err) = frames_of(&p);
    assert!(n > 0 && n < all && err.is_some(), "{n} {err:?}");
}

fn dims() -> Dims {
    Dims {
        x: 2,
        z_r: 1,
        z_e: 1,
        z_i: 1,
    }
}

fn entry(id: &str, metadata: serde_json::Value) -> Entry {
    Entry {
        id: id.into(),
        label: "p".into(),
        metadata,
        source: String::new(),
        codes: Codes {
            r: [1.0, 0.0, 0.0, 0.0],
            x: vec![0.0, 1.0],
            z_r: vec![0.5],
            z_e: vec![0.25],
            z_i: vec![0.125],
            logvar_r: vec![],
            logvar_e: vec![],
            logvar_i: vec![],
        },
    }
}

fn nested(levels: usize) -> serde_json::Value {
    let s = "[".repeat(levels) + &"]".repeat(levels);
    serde_json::from_str(&s).unwrap()
}

#[test]
fn issue_14_3_entries_the_file_could_not_hold_are_refused() {
    let mut g = Gallery::new(dims());
    let big = serde_json::Value::Array(vec![serde_json::json!(1e15); 1_000_000]);
    assert!(g
        .add(entry("big", big))
        .unwrap_err()
        .to_string()
        .contains("bytes as stored"));
    assert!(g
        .add(entry("deep", nested(126)))
        .unwrap_err()
        .to_string()
        .contains("nests"));
    let mut wide = entry("wide", serde_json::Value::Null);
    wide.codes.logvar_i = vec![0.0; 5000];
    assert!(g.add(wide).unwrap_err().to_string().contains("logvar_i"));
    g.add(entry("ok", nested(8))).unwrap();
    assert_eq!(g.len(), 1);
}

#[test]
fn issue_14_3_one_unreadable_entry_does_not_lose_the_file() {
    let mut g = Gallery::new(dims());
    for id in ["a", "b", "c"] {
        g.add(entry(id, serde_json::json!({ "who": id }))).unwrap();
    }
    let mut b = store::to_bytes(&g);
    // Make entry "b" a record this build refuses (intact framing, bad
    // metadata JSON from another writer), then reseal the end record's CRC.
    let at = b.windows(11).position(|w| w == b"{\"who\":\"b\"}").unwrap();
    b[at] = b'X';
    let end = b.len() - (5 + 12);
    let crc = crc32fast::hash(&b[..end]);
    b[end + 5..end + 9].copy_from_slice(&crc.to_le_bytes());
    let back = store::from_bytes(Path::new("g"), &b).unwrap();
    let ids: Vec<&str> = back.entries().map(|e| e.id.as_str()).collect();
    assert_eq!(ids, ["a", "c"]);
    // Bytes after the end record are damage, named.
    let mut t = store::to_bytes(&g);
    t.extend_from_slice(b"garbage");
    let Err(e) = store::from_bytes(Path::new("g"), &t) else {
        panic!("trailing garbage accepted");
    };
    assert!(
        e.to_string().contains("7 bytes after the end record"),
        "{e}"
    );
}

#[test]
fn issue_14_8_configs_that_would_fail_every_frame_are_refused() {
    // replay.toml takes its extrinsic from the recording; give it one to spoil.
    let url = "url = \"recordings/front-3people.mcap\"";
    let extrinsic = "extrinsic = [1.000000, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]";
    let base = std::fs::read_to_string(root().join("pipelines/replay.toml"))
        .unwrap()
        .replace(url, &format!("{url}\n{extrinsic}"));
    let d = tempfile::tempdir().unwrap();
    let zero = format!("extrinsic = [{}]", ["0.0"; 16].join(", "));
    let nan = extrinsic.replacen("1.000000", "nan", 1);
    let scaled = extrinsic.replacen("1.000000", "2.000000", 1);
    let cases = [
        ("std_ratio = 2.0", "std_ratio = inf", "std_ratio"),
        ("queue = 4", "queue = 100000000", "queue"),
        ("voxel = 0.01", "voxel = 1e30", "voxel"),
        (extrinsic, zero.as_str(), "last row"),
        (extrinsic, nan.as_str(), "non-finite"),
        (extrinsic, scaled.as_str(), "not a rotation"),
    ];
    for (i, (from, to, needle)) in cases.into_iter().enumerate() {
        assert!(base.contains(from), "{from}");
        let p = write(
            d.path(),
            &format!("p{i}.toml"),
            base.replace(from, to).as_bytes(),
        );
        assert_clean_error(&scantag_run(&p), needle);
    }
}

#[test]
fn issue_14_8_runs_that_tag_nothing_exit_non_zero() {
    let base = std::fs::read_to_string(root().join("pipelines/replay.toml")).unwrap();
    let d = tempfile::tempdir().unwrap();
    // A recording with no frames (magic only), and one damaged after its
    // first chunk.
    let empty = write(d.path(), "empty.mcap", &[mcap::MAGIC, mcap::MAGIC].concat());
    let run = |rec: &Path| {
        let text = base.replace(
            "url = \"recordings/front-3people.mcap\"",
            &format!("url = {:?}", rec.display().to_string()),
        );
        scantag_run(&write(d.path(), "p.toml", text.as_bytes()))
    };
    assert_clean_error(&run(&empty), "no frames");
    let mut b = recording();
    let at = b.len() / 2;
    b[at] ^= 0x10;
    let damaged = write(d.path(), "damaged.mcap", &b);
    let out = run(&damaged);
    assert_clean_error(&out, "the source failed");
    // The frames before and after the damaged chunk were still tagged.
    let tags = String::from_utf8_lossy(&out.stdout).lines().count();
    assert!(tags > 100, "{tags} tags");
    // A gallery made for another model is refused before the run.
    let model = "path = \"models/small-views-sw30\"";
    assert!(
        base.contains(model),
        "replay.toml's model moved: update this test"
    );
    let text = base.replace(model, "path = \"models/small-digits\"");
    // …and so is a pose model that takes other inputs than the model.
    let p = write(d.path(), "pose-mismatch.toml", text.as_bytes());
    assert_clean_error(&scantag_run(&p), "as a pose model it must take the inputs");
    let pose = "pose_path = \"models/small-bodies\"";
    assert!(
        base.contains(pose),
        "replay.toml's pose model moved: update this test"
    );
    let p = write(d.path(), "mismatch.toml", text.replace(pose, "").as_bytes());
    assert_clean_error(&scantag_run(&p), "codes of sizes");
    // A gallery of another encoder with the same code sizes: before the
    // gallery recorded its encoder this ran, every match meaningless.
    // Without the pose model, z_E is the views model's own…
    let p = write(d.path(), "no-pose.toml", base.replace(pose, "").as_bytes());
    assert_clean_error(
        &scantag_run(&p),
        "was built with model small-views-sw30 with pose model small-bodies; this run \
         encodes with model small-views-sw30, whose codes differ (z_e",
    );
    // …and another views model of the same sizes makes another z_I.
    let other = base.replace(model, "path = \"models/small-views-booth\"");
    let p = write(d.path(), "other-model.toml", other.as_bytes());
    assert_clean_error(
        &scantag_run(&p),
        "this run encodes with model small-views-booth with pose model small-bodies, \
         whose codes differ (z_i",
    );
}

#[test]
fn issue_14_9_empty_results_are_errors_not_empty_files() {
    let d = tempfile::tempdir().unwrap();
    // Thirty copies of one point: the outlier pass (σ = 0) keeps none.
    let mut ply = b"ply\nformat ascii 1.0\nelement vertex 30\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    for _ in 0..30 {
        ply.extend_from_slice(b"1 2 3\n");
    }
    let input = write(d.path(), "same.ply", &ply);
    let out = d.path().join("out.ply");
    let o = Command::new(BIN)
        .arg("preprocess")
        .arg(&input)
        .arg(&out)
        .args(["--outliers", "10,1.0"])
        .output()
        .unwrap();
    assert_clean_error(&o, "left no points");
    assert!(!out.exists(), "no empty output written");
    // A gallery built from a folder with nothing usable.
    let empty = d.path().join("nothing");
    std::fs::create_dir(&empty).unwrap();
    let g = d.path().join("g.gallery");
    let o = Command::new(BIN)
        .args(["gallery", "build", "--model"])
        .arg(root().join("models/untrained-small"))
        .arg("--from")
        .arg(&empty)
        .arg("--out")
        .arg(&g)
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(!g.exists());
}

#[test]
fn issue_14_11_the_binary_finds_its_body_model_from_any_directory() {
    let d = tempfile::tempdir().unwrap();
    let out = Command::new(BIN)
        .current_dir(d.path())
        .args(["body", "rest.obj", "--rest"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mesh = cloud::read_mesh(&d.path().join("rest.obj")).unwrap();
    assert!(mesh.vertices.len() > 1000 && !mesh.faces.is_empty());
    // An explicit path that is not there is still an error naming it.
    let out = Command::new(BIN)
        .current_dir(d.path())
        .args(["body", "x.obj", "--model", "missing.safetensors"])
        .output()
        .unwrap();
    assert_clean_error(&out, "missing.safetensors");
}

/// `scantag inspect X | head`: a reader that has gone is the end of the
/// output, not a crash. Status 141 (128 + SIGPIPE, as a shell reports a
/// tool the signal killed), no panic report on stderr.
#[test]
fn a_closed_stdout_ends_the_command_quietly() {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader); // every write to `writer` now fails with EPIPE
    let child = std::process::Command::new(BIN)
        .args(["inspect", "recordings/front-3people.mcap"])
        .current_dir(root())
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(141), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}
