//! Mutation fuzzing of every parser that reads outside input (#14): PLY,
//! PCD, OBJ, OFF, MCAP (inspect and replay), the gallery file, the WAL and
//! the serial frame decoder. Each target mutates a seed corpus (files our
//! writers make, `tests/data`, the shipped recordings and gallery) with bit
//! flips, byte overwrites with boundary values, insertions, deletions,
//! truncation and splices, for a time budget, and fails on the first input
//! that panics. Run under `prlimit --as` (scripts/test.sh), an allocation
//! beyond the cap aborts the binary, so unbounded reservations fail too.
//!
//! Why not `cargo fuzz`: it needs a nightly toolchain and an ASAN rebuild of
//! every dependency (tract, burn), which this project's 2-core CI cannot
//! afford; this harness has no coverage feedback but runs on stable in the
//! normal test build. `FUZZ_SECONDS` sets the budget per target (default 2;
//! CI uses 20), `FUZZ_SEED` the RNG seed (printed on failure).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scantag::cloud::{self, obj, off, pcd, ply, PointCloud, TriangleMesh};
use scantag::gallery::{store, Dims, Entry, Gallery};
use scantag::model::Codes;
use scantag::recording::reader::{inspect, ReplaySource};
use scantag::recording::{RecordingWriter, SensorMeta, IDENTITY};
use scantag::sensor::depth::{unproject, Intrinsics};
use scantag::sensor::protocol::{self, DepthImage, Frame};
use scantag::sensor::{SensorFrame, Source};

fn budget() -> Duration {
    let s: f64 = std::env::var("FUZZ_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2.0);
    Duration::from_secs_f64(s)
}

fn seed() -> u64 {
    std::env::var("FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(14)
}

const INTERESTING: [u64; 10] = [
    0,
    1,
    0x7f,
    0xff,
    0x7fff,
    0xffff,
    0x7fff_ffff,
    0xffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
];

/// One to eight random edits of `seed`, spliced with `other` sometimes.
fn mutate(rng: &mut ChaCha8Rng, seed: &[u8], other: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..rng.random_range(1..=8) {
        let len = b.len();
        match rng.random_range(0..7) {
            0 if len > 0 => {
                let i = rng.random_range(0..len);
                b[i] ^= 1 << rng.random_range(0..8);
            }
            1 if len > 0 => {
                let i = rng.random_range(0..len);
                b[i] = rng.random();
            }
            2 if len >= 8 => {
                // A boundary value over 1, 2, 4 or 8 bytes: lengths and counts.
                let w = [1usize, 2, 4, 8][rng.random_range(0..4)];
                let i = rng.random_range(0..=len - w);
                let v = INTERESTING[rng.random_range(0..INTERESTING.len())].to_le_bytes();
                b[i..i + w].copy_from_slice(&v[..w]);
            }
            3 => {
                let i = rng.random_range(0..=len);
                let n = rng.random_range(1..=16);
                let ins: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                b.splice(i..i, ins);
            }
            4 if len > 0 => {
                let i = rng.random_range(0..len);
                let n = rng.random_range(1..=(len - i).min(64));
                b.drain(i..i + n);
            }
            5 if len > 0 => b.truncate(rng.random_range(0..len)),
            6 if !other.is_empty() && len > 0 => {
                let i = rng.random_range(0..len);
                let j = rng.random_range(0..other.len());
                let n = rng.random_range(1..=(other.len() - j).min(256));
                b.splice(i..i, other[j..j + n].iter().copied());
            }
            _ => {}
        }
    }
    b
}

/// Feeds mutants of `seeds` to `target` for the budget; panics (with the
/// seed and the input saved) on the first input that panics inside it.
fn fuzz(name: &str, seeds: &[Vec<u8>], target: impl Fn(&[u8])) -> u64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed() ^ name.len() as u64);
    let t0 = Instant::now();
    let mut runs = 0u64;
    for s in seeds {
        target(s); // seeds themselves must pass
    }
    while t0.elapsed() < budget() {
        let a = &seeds[rng.random_range(0..seeds.len())];
        let b = &seeds[rng.random_range(0..seeds.len())];
        let input = mutate(&mut rng, a, b);
        if catch_unwind(AssertUnwindSafe(|| target(&input))).is_err() {
            let out =
                std::env::temp_dir().join(format!("fuzz-{name}-crash-{}.bin", rng.next_u32()));
            std::fs::write(&out, &input).unwrap();
            panic!(
                "{name}: input {} of run {runs} panicked (FUZZ_SEED={}, saved to {})",
                input.len(),
                seed(),
                out.display()
            );
        }
        runs += 1;
    }
    eprintln!(
        "fuzz {name}: {runs} inputs in {:.1} s, no panic",
        t0.elapsed().as_secs_f64()
    );
    runs
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn small_cloud(colors: bool, normals: bool) -> PointCloud {
    let n = 6;
    PointCloud {
        points: (0..n)
            .map(|i| [i as f32, -(i as f32) * 0.5, 1e-3])
            .collect(),
        colors: colors.then(|| (0..n).map(|i| [i as f32 / 8.0, 0.5, 1.0]).collect()),
        normals: normals.then(|| (0..n).map(|_| [0.0, 0.6, 0.8]).collect()),
    }
}

fn tetra() -> TriangleMesh {
    TriangleMesh {
        vertices: vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ],
        faces: vec![[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]],
    }
}

fn written(f: impl Fn(&mut Vec<u8>) -> std::io::Result<()>) -> Vec<u8> {
    let mut b = Vec::new();
    f(&mut b).unwrap();
    b
}

#[test]
fn fuzz_ply() {
    let mut seeds = Vec::new();
    for enc in [
        ply::PlyEncoding::Ascii,
        ply::PlyEncoding::BinaryLittleEndian,
        ply::PlyEncoding::BinaryBigEndian,
    ] {
        seeds.push(written(|w| {
            ply::write(w, &small_cloud(true, true), &[], enc)
        }));
        let m = tetra();
        seeds.push(written(|w| {
            ply::write(
                w,
                &PointCloud::from_points(m.vertices.clone()),
                &m.faces,
                enc,
            )
        }));
    }
    fuzz("ply", &seeds, |b| {
        let _ = ply::parse_cloud(Path::new("f.ply"), b);
        let _ = ply::parse_mesh(Path::new("f.ply"), b);
    });
}

#[test]
fn fuzz_pcd() {
    let mut seeds = Vec::new();
    for enc in [pcd::PcdEncoding::Ascii, pcd::PcdEncoding::Binary] {
        for (c, n) in [(false, false), (true, true)] {
            seeds.push(written(|w| pcd::write(w, &small_cloud(c, n), enc)));
        }
    }
    // A binary_compressed file: the LZF path (all literals).
    let row = [1.0f32, 2.0, 3.0];
    let raw: Vec<u8> = [
        row.map(f32::to_le_bytes).concat(),
        row.map(f32::to_le_bytes).concat(),
    ]
    .concat();
    let mut lzf = Vec::new();
    for chunk in raw.chunks(32) {
        lzf.push((chunk.len() - 1) as u8);
        lzf.extend_from_slice(chunk);
    }
    let mut c = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary_compressed\n".to_vec();
    c.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
    c.extend_from_slice(&(raw.len() as u32).to_le_bytes());
    c.extend_from_slice(&lzf);
    assert_eq!(pcd::parse_cloud(Path::new("c.pcd"), &c).unwrap().len(), 2);
    seeds.push(c);
    fuzz("pcd", &seeds, |b| {
        let _ = pcd::parse_cloud(Path::new("f.pcd"), b);
    });
}

#[test]
fn fuzz_obj_and_off() {
    let template = std::fs::read(root().join("tests/data/anny_template.obj")).unwrap();
    let head: Vec<u8> = template.iter().copied().take(4000).collect();
    let seeds = vec![
        written(|w| obj::write(w, &tetra())),
        head,
        b"mtllib x.mtl\no a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\nusemtl m\nf 1/1/1 2/1/1 3/1/1\nf -1 -2 -3\n".to_vec(),
    ];
    fuzz("obj", &seeds, |b| {
        let _ = obj::parse_mesh(Path::new("f.obj"), b);
    });
    let seeds = vec![
        written(|w| off::write(w, &tetra())),
        b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n4 0 1 2 0\n".to_vec(),
    ];
    fuzz("off", &seeds, |b| {
        if let Ok(t) = std::str::from_utf8(b) {
            let _ = off::parse_mesh(Path::new("f.off"), t);
        }
    });
}

const K: Intrinsics = Intrinsics {
    fx: 20.0,
    fy: 20.0,
    cx: 7.5,
    cy: 5.5,
    depth_scale_m: 0.001,
};

fn tiny_recording(dir: &Path) -> Vec<u8> {
    let p = dir.join("seed.mcap");
    let mut w = RecordingWriter::create(&p).unwrap();
    w.add_sensor(SensorMeta {
        id: "a".into(),
        extrinsic: IDENTITY,
        intrinsics: Some(K),
    })
    .unwrap();
    for seq in 0..4u64 {
        let img = DepthImage {
            seq: seq as u32,
            device_time_us: seq * 33_333,
            width: 16,
            height: 12,
            depth: (0..192u32)
                .map(|i| (1000 + i * 7 + seq as u32) as u16)
                .collect(),
        };
        w.write_frame(&SensorFrame {
            sensor: "a".into(),
            seq,
            stamp_ns: seq * 33_333_000,
            width: 16,
            height: 12,
            cloud: unproject(&img, &K),
            ground_truth: Some(format!("{{\"seq\":{seq}}}")),
            depth: Some(Arc::new(img)),
            intrinsics: Some(K),
            members: Vec::new(),
            member_depth: Vec::new(),
        })
        .unwrap();
        w.flush().unwrap();
    }
    w.finish().unwrap();
    std::fs::read(&p).unwrap()
}

#[test]
fn fuzz_mcap() {
    let d = tempfile::tempdir().unwrap();
    let mut seeds = vec![tiny_recording(d.path())];
    // The head of a shipped recording (header, metadata, first chunk).
    let shipped = std::fs::read(root().join("recordings/enrol-3people.mcap")).unwrap();
    seeds.push(shipped[..shipped.len().min(48 << 10)].to_vec());
    let p = d.path().join("f.mcap");
    fuzz("mcap", &seeds, |b| {
        std::fs::write(&p, b).unwrap();
        let _ = inspect(&p);
        if let Ok(mut src) = ReplaySource::open(&p, false) {
            while let Ok(Some(_)) = src.next_frame() {}
        }
    });
}

fn entry(i: usize) -> Entry {
    Entry {
        id: format!("e{i}"),
        label: format!("l{}", i % 2),
        metadata: serde_json::json!({"i": i, "tags": ["a", [1.5e15, null]]}),
        source: "fuzz".into(),
        codes: Codes {
            r: [1.0, 0.0, 0.0, 0.0],
            x: vec![i as f32, 1.0],
            z_r: vec![0.5],
            z_e: vec![0.25 * i as f32],
            z_i: vec![0.125],
            logvar_r: vec![-1.0],
            logvar_e: vec![],
            logvar_i: vec![0.0],
        },
    }
}

#[test]
fn fuzz_gallery_and_wal() {
    let mut g = Gallery::new(Dims {
        x: 2,
        z_r: 1,
        z_e: 1,
        z_i: 1,
    });
    for i in 0..3 {
        g.add(entry(i)).unwrap();
    }
    let mut seeds = vec![store::to_bytes(&g)];
    seeds.push(
        std::fs::read(root().join("recordings/3people-enrolled.gallery")).unwrap()[..4096].to_vec(),
    );
    fuzz("gallery", &seeds, |b| {
        let _ = store::from_bytes(Path::new("f.gallery"), b);
    });
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("g.wal");
    let mut w = scantag::daemon::wal::Wal::open(&p, 0).unwrap();
    for i in 0..3 {
        w.append(&scantag::daemon::wal::Op::Add {
            entry: Box::new(entry(i)),
        })
        .unwrap();
    }
    w.append(&scantag::daemon::wal::Op::Remove { id: "e1".into() })
        .unwrap();
    drop(w);
    let seeds = vec![std::fs::read(&p).unwrap()];
    fuzz("wal", &seeds, |b| {
        std::fs::write(&p, b).unwrap();
        let _ = scantag::daemon::wal::replay(&p);
    });
}

#[test]
fn fuzz_serial_frames() {
    let img = DepthImage {
        seq: 3,
        device_time_us: 100_000,
        width: 8,
        height: 6,
        depth: (0..48).map(|i| 900 + i as u16).collect(),
    };
    let mut stream = protocol::encode(&Frame::Depth(img));
    stream.extend(protocol::encode(&Frame::GroundTruth(
        3,
        "{\"beta\":[0.5]}".into(),
    )));
    stream.extend(protocol::encode(&Frame::Nack(2, "bad rate".into())));
    stream.extend(protocol::encode_raw(0x7e, b"unknown type"));
    let seeds = vec![stream];
    fuzz("serial", &seeds, |b| {
        let mut dec = protocol::Decoder::new(1 << 16);
        // Whole, then byte by byte: the decoder is streaming.
        dec.push(b, |_| {});
        let mut dec = protocol::Decoder::new(1 << 16);
        for c in b.chunks(3) {
            dec.push(c, |_| {});
        }
    });
}

#[test]
fn fuzz_open_file_formats_by_extension() {
    // The dispatch path the CLI uses (read_cloud / read_mesh), on a mutated
    // PLY renamed to every extension.
    let d = tempfile::tempdir().unwrap();
    let seeds = vec![written(|w| {
        ply::write(w, &small_cloud(true, false), &[], ply::PlyEncoding::Ascii)
    })];
    let paths: Vec<_> = ["ply", "pcd", "obj", "off"]
        .iter()
        .map(|e| d.path().join(format!("f.{e}")))
        .collect();
    fuzz("dispatch", &seeds, |b| {
        for p in &paths {
            std::fs::write(p, b).unwrap();
            let _ = cloud::read_cloud(p);
            let _ = cloud::read_mesh(p);
        }
    });
}
