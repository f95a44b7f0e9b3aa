//! Gallery (issues #6, #16): queries equal brute-force exact kNN for every
//! space (property test over random codes, kd-tree and flat-scan paths),
//! also while adds, removes and merges interleave — inline, and as the
//! daemon runs them (a merge taken, writes landing, then installed) —; the
//! file round-trips, and damaged files are clear errors.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use scantag::gallery::people::people_by_mean;
use scantag::gallery::{
    brute_force, store, Dims, Entry, Gallery, Hit, Match, MergeKind, Space, MIN_MINOR_DELTA,
};
use scantag::model::Codes;

fn codes<R: Rng>(rng: &mut R, d: Dims, clustered: bool) -> Codes {
    let mut v = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| {
                if clustered {
                    (rng.random_range(0..4) as f32) + 0.01 * rng.random::<f32>()
                } else {
                    rng.random_range(-3.0..3.0)
                }
            })
            .collect()
    };
    let r = v(4);
    Codes {
        r: [r[0], r[1], r[2], r[3]],
        x: v(d.x),
        z_r: v(d.z_r),
        z_e: v(d.z_e),
        z_i: v(d.z_i),
        logvar_r: v(d.z_r),
        logvar_e: v(d.z_e),
        logvar_i: v(d.z_i),
    }
}

/// Small code sizes for the write-path tests.
const SMALL: Dims = Dims {
    x: 6,
    z_r: 4,
    z_e: 3,
    z_i: 2,
};

fn gallery(n: usize, d: Dims, seed: u64, clustered: bool) -> Gallery {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut g = Gallery::new(d);
    for i in 0..n {
        g.add(Entry {
            id: format!("e{i}"),
            label: format!("p{}", i % 7),
            metadata: serde_json::json!({"i": i}),
            source: String::new(),
            codes: codes(&mut rng, d, clustered),
        })
        .unwrap();
    }
    g
}

/// The gallery's answer has brute force's length and distances (ties may
/// reorder ids).
fn same_distances(space: Space, got: &[Match], want: &[Hit]) -> Result<(), TestCaseError> {
    prop_assert_eq!(got.len(), want.len());
    for (a, b) in got.iter().zip(want) {
        prop_assert!(
            (a.distance - b.dist_sq.sqrt()).abs() <= 1e-4 * (1.0 + a.distance),
            "{:?}: {} vs {}",
            space,
            a.distance,
            b.dist_sq.sqrt()
        );
    }
    Ok(())
}

/// The `person` space against the plain group-average-sort over `live`
/// (in insertion order): the same distances in order, and each person
/// named at the distance and entry count the plain computation gives them
/// (ties may reorder labels).
fn same_people(g: &Gallery, live: &[Entry], q: &[f32], k: usize) -> Result<(), TestCaseError> {
    let got = g.query(Space::Person, q, k).unwrap();
    let rows = || {
        live.iter()
            .map(|e| (e.label.as_str(), e.codes.z_i.as_slice()))
    };
    let want = people_by_mean(rows(), q, k);
    let all = people_by_mean(rows(), q, usize::MAX);
    prop_assert_eq!(got.len(), want.len());
    for (a, b) in got.iter().zip(&want) {
        let tol = 1e-4 * (1.0 + a.distance);
        prop_assert!(
            (a.distance - b.dist_sq.sqrt()).abs() <= tol,
            "{} vs {}",
            a.distance,
            b.dist_sq.sqrt()
        );
        let same = all.iter().find(|p| p.label == a.label).unwrap();
        prop_assert!((a.distance - same.dist_sq.sqrt()).abs() <= tol);
        prop_assert_eq!(&a.id, &a.label);
        prop_assert_eq!(a.metadata["entries"].as_u64(), Some(same.entries as u64));
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn queries_equal_brute_force_in_every_space(seed in any::<u64>(), n in 1usize..600, k in 1usize..12, ze in 1usize..10, zi in 1usize..8, clustered in any::<bool>()) {
        let d = Dims { x: 24, z_r: 4, z_e: ze, z_i: zi };
        let g = gallery(n, d, seed, clustered);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 1);
        for space in Space::ALL {
            let rows: Vec<Vec<f32>> = g.entries().map(|e| space.vector(&e.codes)).collect();
            for _ in 0..5 {
                let q = space.vector(&codes(&mut rng, d, clustered));
                let got = g.query(space, &q, k).unwrap();
                same_distances(space, &got, &brute_force(&rows, &q, k))?;
            }
        }
        let live: Vec<Entry> = g.entries().cloned().collect();
        for _ in 0..5 {
            same_people(&g, &live, &codes(&mut rng, d, clustered).z_i, k)?;
        }
    }
}

/// One step of the interleaved-writes property.
#[derive(Debug, Clone)]
enum Step {
    /// Add this many entries.
    Add(usize),
    /// Remove the live entry at this position (mod the live count).
    Remove(usize),
    /// Take a merge job now (full or minor); it is installed at the next
    /// `Install`.
    TakeMerge(MergeKind),
    /// Install the job taken (if any), after whatever writes came between.
    Install,
    /// Merge inline.
    Build,
    /// Query every space and compare with brute force.
    Query,
}

fn step() -> impl Strategy<Value = Step> {
    prop_oneof![
        4 => (1usize..40).prop_map(Step::Add),
        3 => any::<usize>().prop_map(Step::Remove),
        1 => Just(Step::TakeMerge(MergeKind::Full)),
        2 => Just(Step::TakeMerge(MergeKind::Minor)),
        1 => Just(Step::Install),
        1 => Just(Step::Build),
        2 => Just(Step::Query),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]
    #[test]
    fn queries_stay_exact_while_writes_and_merges_interleave(
        seed in any::<u64>(),
        steps in proptest::collection::vec(step(), 1..40),
        k in 1usize..8,
        auto in any::<bool>(),
    ) {
        let d = Dims { x: 16, z_r: 4, z_e: 3, z_i: 2 };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut g = Gallery::new(d);
        g.set_auto_merge(auto);
        // The model: live entries in insertion order.
        let mut model: Vec<Entry> = Vec::new();
        let mut job = None;
        let mut next = 0usize;
        for s in steps.iter().chain([Step::Query].iter()) {
            match s {
                Step::Add(n) => {
                    for _ in 0..*n {
                        let e = Entry {
                            id: format!("e{next}"),
                            label: format!("p{}", next % 5),
                            metadata: serde_json::Value::Null,
                            source: String::new(),
                            // Clustered: many equal coordinates, as re-enrolled codes give.
                            codes: codes(&mut rng, d, true),
                        };
                        next += 1;
                        g.add(e.clone()).unwrap();
                        model.push(e);
                    }
                }
                Step::Remove(i) => {
                    if !model.is_empty() {
                        let e = model.remove(i % model.len());
                        let got = g.remove(&e.id).unwrap();
                        prop_assert_eq!(got, e);
                    }
                }
                Step::TakeMerge(kind) => job = Some(g.merge_job_of(*kind)),
                Step::Install => {
                    if let Some(j) = job.take() {
                        g.install(j.run());
                    }
                }
                Step::Build => g.build_indexes(),
                Step::Query => {
                    prop_assert_eq!(g.len(), model.len());
                    prop_assert!(g.entries().eq(model.iter()), "entries out of insertion order");
                    for e in &model {
                        prop_assert!(g.contains(&e.id) && g.get(&e.id) == Some(e));
                    }
                    for space in Space::ALL {
                        let rows: Vec<Vec<f32>> = model.iter().map(|e| space.vector(&e.codes)).collect();
                        for _ in 0..3 {
                            let q = space.vector(&codes(&mut rng, d, true));
                            let got = g.query(space, &q, k).unwrap();
                            same_distances(space, &got, &brute_force(&rows, &q, k))?;
                            for a in &got {
                                prop_assert!(model.iter().any(|e| e.id == a.id), "a removed entry {} came back", a.id);
                            }
                        }
                    }
                    // People: several per label, some removed, some pending.
                    for _ in 0..3 {
                        same_people(&g, &model, &codes(&mut rng, d, true).z_i, k)?;
                    }
                    // A snapshot taken now answers the same later, whatever is written.
                    let snap = g.snapshot();
                    prop_assert_eq!(snap.len(), model.len());
                }
            }
        }
        // Removed ids can be added again.
        if let Some(e) = model.first().cloned() {
            g.remove(&e.id).unwrap();
            g.add(e.clone()).unwrap();
            prop_assert_eq!(g.get(&e.id), Some(&e));
        }
    }
}

#[test]
fn a_snapshot_does_not_see_later_writes() {
    let d = SMALL;
    let mut g = gallery(100, d, 5, false);
    let before = g.snapshot();
    let q = g.get("e10").unwrap().codes.z_e.clone();
    let first = before.query(Space::Pose, &q, 1).unwrap();
    assert_eq!(first[0].id, "e10");
    g.remove("e10").unwrap();
    let job = g.merge_job();
    g.install(job.run());
    assert_eq!(before.query(Space::Pose, &q, 1).unwrap(), first);
    assert_eq!(before.len(), 100);
    assert_ne!(g.query(Space::Pose, &q, 1).unwrap()[0].id, "e10");
    assert_eq!(g.len(), 99);
}

/// The daemon's order of merges: a full one, then minor ones folding the
/// delta into the recent segment while removes land in all three tiers;
/// the minor merge drops only the tombstones of entries after the base,
/// and queries stay exact throughout.
#[test]
fn minor_merges_fold_the_delta_and_keep_base_tombstones() {
    let d = SMALL;
    let mut g = gallery(2000, d, 8, false);
    g.set_auto_merge(false);
    g.build_indexes();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut model: Vec<Entry> = g.entries().cloned().collect();
    let mut add = |g: &mut Gallery, model: &mut Vec<Entry>, n: usize, from: usize| {
        for i in from..from + n {
            let e = Entry {
                id: format!("n{i}"),
                label: format!("p{}", i % 7),
                metadata: serde_json::Value::Null,
                source: String::new(),
                codes: codes(&mut rng, d, false),
            };
            g.add(e.clone()).unwrap();
            model.push(e);
        }
    };
    add(&mut g, &mut model, MIN_MINOR_DELTA, 0);
    assert!(g.needs_merge());
    let job = g.merge_job();
    assert_eq!(job.kind(), MergeKind::Minor);
    // A base entry and a delta entry removed while the job runs.
    g.remove("e5").unwrap();
    g.remove("n3").unwrap();
    model.retain(|e| e.id != "e5" && e.id != "n3");
    assert!(g.install(job.run()));
    assert_eq!(g.pending(), MIN_MINOR_DELTA + 2, "recent + dead");
    assert!(!g.needs_merge());
    // Now in the recent segment: removed, then a second minor merge.
    g.remove("n10").unwrap();
    model.retain(|e| e.id != "n10");
    add(&mut g, &mut model, MIN_MINOR_DELTA, 1000);
    let job = g.merge_job();
    assert_eq!(job.kind(), MergeKind::Minor);
    assert!(g.install(job.run()));
    // e5 stays dead (its row is still in the base's index); n3 and n10
    // were dropped with the rebuilt recent segment.
    assert_eq!(g.pending(), 2 * MIN_MINOR_DELTA - 2 + 1);
    for space in Space::ALL {
        let rows: Vec<Vec<f32>> = model.iter().map(|e| space.vector(&e.codes)).collect();
        for t in 0..20 {
            let q = space.vector(&codes(&mut rng, d, false));
            let k = 1 + t % 7;
            let got = g.query(space, &q, k).unwrap();
            let want = brute_force(&rows, &q, k);
            assert_eq!(got.len(), want.len());
            for (a, b) in got.iter().zip(&want) {
                assert_eq!(a.distance, b.dist_sq.sqrt(), "{space:?} query {t}");
            }
        }
    }
    assert_eq!(g.len(), model.len());
    assert!(g.get("e5").is_none() && g.get("n10").is_none() && g.get("n11").is_some());
    assert!(
        g.entries().eq(model.iter()),
        "entries out of insertion order"
    );
    // A full merge folds everything.
    g.build_indexes();
    assert_eq!(g.pending(), 0);
    assert_eq!(g.len(), model.len());
}

#[test]
fn a_stale_merge_is_refused() {
    let d = SMALL;
    let mut g = gallery(20, d, 6, false);
    let old = g.merge_job();
    g.build_indexes();
    g.remove("e1").unwrap();
    g.build_indexes();
    assert!(
        !g.install(old.run()),
        "a merge of an older segment was installed"
    );
    assert!(!g.contains("e1") && g.get("e1").is_none());
    assert_eq!(g.len(), 19);
}

#[test]
fn low_dimensional_spaces_use_the_kd_tree_and_high_ones_brute_force() {
    let g = gallery(
        200,
        Dims {
            x: 64,
            z_r: 4,
            z_e: 8,
            z_i: 5,
        },
        1,
        false,
    );
    assert!(g.uses_kd_tree(Space::Pose) && g.uses_kd_tree(Space::Shape));
    assert!(!g.uses_kd_tree(Space::Ae) && !g.uses_kd_tree(Space::Full));
}

#[test]
fn add_remove_and_validation() {
    let d = SMALL;
    let mut g = gallery(10, d, 2, false);
    let e = g.entries().nth(3).unwrap().clone();
    assert!(g.add(e.clone()).is_err(), "duplicate id");
    let removed = g.remove("e3").unwrap();
    assert_eq!(removed.id, "e3");
    let hit = g.query(Space::Full, &removed.codes.z(), 1).unwrap();
    assert_ne!(hit[0].id, "e3");
    assert!(g.remove("e3").is_none());
    assert!(g.query(Space::Pose, &[0.0; 4], 1).is_err(), "wrong width");
    assert!(
        g.query(Space::Pose, &[f32::NAN, 0.0, 0.0], 1).is_err(),
        "NaN"
    );
    assert!(g.query(Space::Pose, &[0.0; 3], 0).is_err(), "k = 0");
    let mut bad = e;
    bad.id = "new".into();
    bad.codes.z_i = vec![0.0; 3];
    assert!(g.add(bad).is_err(), "wrong code size");
    // A query exactly at an entry finds it at distance 0.
    let target = g.entries().nth(5).unwrap().clone();
    let m = g.query(Space::Shape, &target.codes.z_i, 1).unwrap();
    assert_eq!(m[0].distance, 0.0);
}

/// A v1 file as builds before #16 wrote it: JSON entry records.
fn v1_bytes(d: Dims, entries: &[Entry]) -> Vec<u8> {
    let mut out = b"STAGGALL".to_vec();
    out.extend(1u16.to_le_bytes());
    out.extend(1u16.to_le_bytes());
    let rec = |out: &mut Vec<u8>, kind: u8, b: &[u8]| {
        out.push(kind);
        out.extend((b.len() as u32).to_le_bytes());
        out.extend_from_slice(b);
    };
    rec(&mut out, 1, &serde_json::to_vec(&d).unwrap());
    for e in entries {
        rec(&mut out, 2, &serde_json::to_vec(e).unwrap());
    }
    let crc = crc32fast::hash(&out);
    let mut end = crc.to_le_bytes().to_vec();
    end.extend((entries.len() as u64).to_le_bytes());
    rec(&mut out, 0xFF, &end);
    out
}

#[test]
fn binary_records_round_trip_bit_for_bit_and_v1_files_still_load() {
    let d = Dims {
        x: 7,
        z_r: 4,
        z_e: 3,
        z_i: 2,
    };
    let mut g = gallery(30, d, 9, false);
    // Values JSON text would not keep: subnormals, -0.0, extremes; no log σ²;
    // metadata of every JSON kind; non-ASCII names.
    let mut odd = g.get("e1").unwrap().clone();
    odd.id = "überµ".into();
    odd.label = "名前".into();
    odd.source = String::new();
    odd.codes.x = vec![
        f32::MIN_POSITIVE / 3.0,
        -0.0,
        f32::MAX,
        f32::MIN,
        1e-38,
        3.0,
        -7.5,
    ];
    odd.codes.logvar_r.clear();
    odd.codes.logvar_e.clear();
    odd.codes.logvar_i.clear();
    odd.metadata = serde_json::json!({"a": [1, 2.5, null, true, "s"], "b": {}});
    g.add(odd.clone()).unwrap();
    let back = store::from_bytes(std::path::Path::new("g"), &store::to_bytes(&g)).unwrap();
    assert!(back.entries().eq(g.entries()));
    let got = back.get("überµ").unwrap();
    for (a, b) in got.codes.x.iter().zip(&odd.codes.x) {
        assert_eq!(a.to_bits(), b.to_bits());
    }
    assert!(got.codes.logvar_i.is_empty());
    // v1 (JSON records) is still read, as written before #16.
    let entries: Vec<Entry> = g.entries().cloned().collect();
    let old = store::from_bytes(std::path::Path::new("old"), &v1_bytes(d, &entries)).unwrap();
    assert!(old.entries().eq(g.entries()));
    // A binary record cut short inside its codes is skipped and named, not a panic.
    let mut b = store::to_bytes(&back);
    let at = b.windows(7).position(|w| w == "überµ".as_bytes()).unwrap();
    let rec_start = at - 4 - 5; // kind + len before the id's length prefix
    let len = u32::from_le_bytes(b[rec_start + 1..rec_start + 5].try_into().unwrap());
    b[rec_start + 1..rec_start + 5].copy_from_slice(&(len - 9).to_le_bytes());
    b.drain(rec_start + 5 + (len as usize - 9)..rec_start + 5 + len as usize);
    let end = b.len() - (5 + 12);
    let crc = crc32fast::hash(&b[..end]);
    b[end + 5..end + 9].copy_from_slice(&crc.to_le_bytes());
    let cut = store::from_bytes(std::path::Path::new("g"), &b).unwrap();
    assert_eq!(cut.len(), 30);
    assert!(cut.get("überµ").is_none());
}

#[test]
fn file_round_trip_and_damage() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("g.gallery");
    let g = gallery(
        50,
        Dims {
            x: 16,
            z_r: 4,
            z_e: 8,
            z_i: 5,
        },
        3,
        false,
    );
    store::save(&g, &p).unwrap();
    let back = store::load(&p).unwrap();
    assert!(back.entries().eq(g.entries()));
    let q = g.entries().nth(7).unwrap().codes.z_e.clone();
    assert_eq!(
        back.query(Space::Pose, &q, 3).unwrap(),
        g.query(Space::Pose, &q, 3).unwrap()
    );
    let bytes = std::fs::read(&p).unwrap();
    for (name, damaged) in [
        ("truncated", bytes[..bytes.len() - 20].to_vec()),
        ("flipped", {
            let mut b = bytes.clone();
            b[200] ^= 0x20;
            b
        }),
        ("magic", {
            let mut b = bytes.clone();
            b[0] = b'X';
            b
        }),
    ] {
        let e = store::from_bytes(&p, &damaged)
            .err()
            .unwrap_or_else(|| panic!("{name} accepted"))
            .to_string();
        assert!(e.contains("g.gallery") && e.contains("byte"), "{name}: {e}");
    }
    let mut newer = bytes.clone();
    newer[10] = 9; // minimum readable version 9
    assert!(store::from_bytes(&p, &newer)
        .err()
        .unwrap()
        .to_string()
        .contains("v9"));
}

/// The provenance record (format v3) round-trips; a file without it (v2,
/// as written before) loads with none; a record this build cannot read is
/// skipped with the entries kept; a v2 reader would skip the record as an
/// unknown kind, which the minimum readable version (2) still promises.
#[test]
fn the_encoder_record_round_trips_and_is_optional() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let enc = scantag::model::TagEncoder::load(
        &root.join("small-views-sw30"),
        Some(&root.join("small-bodies")),
    )
    .unwrap();
    let mut g = Gallery::for_encoder(&enc).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    for i in 0..5 {
        g.add(Entry {
            id: format!("e{i}"),
            label: "p".into(),
            metadata: serde_json::Value::Null,
            source: String::new(),
            codes: codes(&mut rng, g.dims(), false),
        })
        .unwrap();
    }
    let p = g.provenance().unwrap().clone();
    assert_eq!(p.model, "small-views-sw30");
    assert_eq!(p.pose_model.as_deref(), Some("small-bodies"));
    let bytes = store::to_bytes(&g);
    assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), 3);
    assert_eq!(u16::from_le_bytes([bytes[10], bytes[11]]), 2);
    let back = store::from_bytes(std::path::Path::new("g"), &bytes).unwrap();
    assert_eq!(back.provenance(), Some(&p));
    assert!(back.entries().eq(g.entries()));

    g.set_provenance(None);
    let bare = store::from_bytes(std::path::Path::new("g"), &store::to_bytes(&g)).unwrap();
    assert!(bare.provenance().is_none());
    assert!(bare.entries().eq(g.entries()));

    // The record's JSON damaged by another writer (the CRC recomputed, so
    // only the record is wrong): skipped, every entry kept.
    let mut b = bytes.clone();
    let at = b.windows(7).position(|w| w == b"\"model\"").unwrap();
    b[at + 1..at + 6].copy_from_slice(b"mode!");
    let end = b.len() - (5 + 12);
    let crc = crc32fast::hash(&b[..end]);
    b[end + 5..end + 9].copy_from_slice(&crc.to_le_bytes());
    let skipped = store::from_bytes(std::path::Path::new("g"), &b).unwrap();
    assert!(skipped.provenance().is_none());
    assert_eq!(skipped.len(), 5);
}
