//! Tests of `knn_grid`: the grid against kiddo's kd-tree (the reference)
//! and every kernel against the scalar one, on shaped and random clouds.

use super::*;
use proptest::prelude::*;

/// The kd-tree twin (kiddo, f64, sorted kNN).
fn kiddo_means(points: &[[f32; 3]], k: usize) -> Vec<f64> {
    let pts: Vec<[f64; 3]> = points.iter().map(|p| p.map(f64::from)).collect();
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&pts).unwrap();
    let k = NonZeroUsize::new(k.clamp(1, pts.len())).unwrap();
    pts.iter()
        .map(|q| {
            let nn = tree
                .query(q)
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .execute();
            nn.iter().fold(0.0f64, |a, r| a + r.distance.sqrt()) / nn.len() as f64
        })
        .collect()
}

fn assert_same(points: &[[f32; 3]], k: usize, threads: usize) {
    let grid = mean_knn_distances(points, k, threads);
    // The scalar kernel, the portable twin of the vector one, gives the
    // same bits (knn_kernel.rs).
    let scalar = mean_knn_distances_on(points, k, threads, Kernel::Scalar);
    assert!(
        grid.iter()
            .zip(&scalar)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "k={k}: the {:?} kernel's means differ from the scalar kernel's",
        Kernel::detect()
    );
    let tree = kiddo_means(points, k);
    for (i, (a, b)) in grid.iter().zip(&tree).enumerate() {
        assert!(
            (a - b).abs() <= 1e-12 * b.abs().max(1e-12),
            "point {i} k={k}: grid {a} vs kd-tree {b}"
        );
    }
}

#[test]
fn equals_kd_tree_on_shaped_clouds() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    // A thin slab, a line, a dense blob with far outliers, duplicates.
    let slab: Vec<[f32; 3]> = (0..4000)
        .map(|_| [rng.random(), rng.random(), rng.random::<f32>() * 0.01])
        .collect();
    let line: Vec<[f32; 3]> = (0..500).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
    let mut blob: Vec<[f32; 3]> = (0..3000)
        .map(|_| {
            [
                rng.random::<f32>() * 0.1,
                rng.random::<f32>() * 0.1,
                rng.random(),
            ]
        })
        .collect();
    blob.extend([[40.0, -3.0, 2.0], [-25.0, 9.0, 0.5], [0.05, 0.05, 30.0]]);
    let dups: Vec<[f32; 3]> = (0..300).map(|i| [(i % 3) as f32, 0.0, 0.0]).collect();
    for cloud in [&slab, &line, &blob, &dups] {
        for k in [1, 2, 8, 20, 60] {
            assert_same(cloud, k, 2);
        }
    }
    assert_same(&slab, 20, 1);
    assert_same(&slab, 20, 7);
}

/// Every column range the z tables give equals the binary search's, on
/// every column and z-range of a body-like grid (all its columns tabled)
/// and on a grid stretched by a far outlier (whose column searches).
#[test]
fn z_tables_equal_column_search() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let pts: Vec<[f32; 3]> = (0..3000)
        .map(|_| {
            [
                rng.random::<f32>() * 0.4,
                rng.random::<f32>() * 0.3,
                rng.random::<f32>() * 1.8,
            ]
        })
        .collect();
    let check = |grid: &Grid, zs: &[i64]| {
        let mut tabled = 0;
        for x in -1..=grid.dims[0] {
            for y in -1..=grid.dims[1] {
                if (0..grid.dims[0]).contains(&x) && (0..grid.dims[1]).contains(&y) {
                    let c = (x * grid.dims[1] + y) as usize;
                    tabled += usize::from(grid.z_table_at[c] < grid.z_table_at[c + 1]);
                }
                for &z0 in zs {
                    for z1 in [z0 - 1, z0, z0 + 2, grid.dims[2] + 1] {
                        let got = grid.column(x, y, z0, z1);
                        let (a, b) = (z0.max(0), z1.min(grid.dims[2] - 1));
                        let inside = (0..grid.dims[0]).contains(&x)
                            && (0..grid.dims[1]).contains(&y)
                            && a <= b;
                        let want = if inside {
                            grid.column_searched(x, y, grid.key(x, y, a), grid.key(x, y, b))
                        } else {
                            0..0
                        };
                        assert_eq!(got, want, "column ({x}, {y}) z {z0}..={z1}");
                    }
                }
            }
        }
        tabled
    };
    let (lo, hi) = ([0.0; 3], [0.4, 0.3, 1.8]);
    let grid = Grid::new(&pts, 0.05, lo, hi);
    let all: Vec<i64> = (-1..=grid.dims[2]).collect();
    let nonempty = grid.column_start.windows(2).filter(|w| w[0] < w[1]).count();
    assert_eq!(check(&grid, &all), nonempty, "every nonempty column tabled");
    let mut far = pts.clone();
    far.push([0.0, 0.0, 5.0e4]);
    let grid = Grid::new(&far, 0.05, lo, [0.4, 0.3, 5.0e4]);
    let top = grid.dims[2] - 1;
    let some: Vec<i64> = (-1..40).chain(top - 2..=top + 1).collect();
    let nonempty = grid.column_start.windows(2).filter(|w| w[0] < w[1]).count();
    assert_eq!(
        check(&grid, &some),
        nonempty - 1,
        "the far point's column searches"
    );
}

#[test]
fn tiny_clouds() {
    assert!(mean_knn_distances(&[], 5, 2).is_empty());
    assert_eq!(mean_knn_distances(&[[1.0, 2.0, 3.0]], 5, 2), vec![0.0]);
    let two = [[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]];
    assert_eq!(mean_knn_distances(&two, 2, 2), vec![2.5, 2.5]);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn equals_kd_tree(
        pts in prop::collection::vec(prop::array::uniform3(-5.0f32..5.0), 1..400),
        k in 1usize..40,
        scale in prop::sample::select(vec![1e-3f32, 1.0, 1e3]),
    ) {
        let pts: Vec<[f32; 3]> = pts.iter().map(|p| p.map(|v| v * scale)).collect();
        assert_same(&pts, k, 3);
    }
}
