//! Gallery (issue #6): queries equal brute-force exact kNN for every space
//! (property test over random codes, kd-tree and brute-force paths), the
//! file round-trips, and damaged files are clear errors.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use scantag::gallery::{brute_force, store, Dims, Entry, Gallery, Space};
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

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn queries_equal_brute_force_in_every_space(seed in any::<u64>(), n in 1usize..600, k in 1usize..12, ze in 1usize..10, zi in 1usize..8, clustered in any::<bool>()) {
        let d = Dims { x: 24, z_r: 4, z_e: ze, z_i: zi };
        let mut g = gallery(n, d, seed, clustered);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 1);
        for space in Space::ALL {
            let rows: Vec<Vec<f32>> = g.entries().iter().map(|e| space.vector(&e.codes)).collect();
            for _ in 0..5 {
                let q = space.vector(&codes(&mut rng, d, clustered));
                let got = g.query(space, &q, k).unwrap();
                let want = brute_force(&rows, &q, k);
                prop_assert_eq!(got.len(), want.len());
                // Distances must agree (ties may reorder ids).
                for (a, b) in got.iter().zip(&want) {
                    prop_assert!((a.distance - b.dist_sq.sqrt()).abs() <= 1e-4 * (1.0 + a.distance), "{:?}: {} vs {}", space, a.distance, b.dist_sq.sqrt());
                }
            }
        }
    }
}

#[test]
fn low_dimensional_spaces_use_the_kd_tree_and_high_ones_brute_force() {
    let mut g = gallery(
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
    let d = Dims {
        x: 6,
        z_r: 4,
        z_e: 3,
        z_i: 2,
    };
    let mut g = gallery(10, d, 2, false);
    let e = g.entries()[3].clone();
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
    let target = g.entries()[5].clone();
    let m = g.query(Space::Shape, &target.codes.z_i, 1).unwrap();
    assert_eq!(m[0].distance, 0.0);
}

#[test]
fn file_round_trip_and_damage() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("g.gallery");
    let mut g = gallery(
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
    let mut back = store::load(&p).unwrap();
    assert_eq!(back.entries(), g.entries());
    let q = g.entries()[7].codes.z_e.clone();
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
