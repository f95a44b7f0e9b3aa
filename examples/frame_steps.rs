#![allow(clippy::unwrap_used, clippy::expect_used)]
use scantag::preprocess::*;
use scantag::sensor::Source;
use std::time::Instant;
fn main() {
    let dir = std::env::args().nth(1).unwrap();
    let size = std::env::args().nth(2).unwrap();
    let voxel: f64 = std::env::args()
        .nth(3)
        .map(|s| s.parse().unwrap())
        .unwrap_or(0.01);
    let exts: [[f64; 16]; 3] = [
        [
            1.0, 0.0, 0.0, 0.0, -0.0, -0.038433, 0.999261, -2.6, 0.0, -0.999261, -0.038433, 0.1,
            0.0, 0.0, 0.0, 1.0,
        ],
        [
            -0.536875, 0.096423, -0.838133, 2.2, 0.843661, 0.061360, -0.533358, 1.4, 0.0,
            -0.993447, -0.114291, 0.3, 0.0, 0.0, 0.0, 1.0,
        ],
        [
            -0.536875, 0.064516, 0.841191, -2.2, -0.843661, -0.041056, -0.535303, 1.4, 0.0,
            -0.997072, 0.076472, -0.2, 0.0, 0.0, 0.0, 1.0,
        ],
    ];
    let mut srcs: Vec<_> = (0..3)
        .map(|i| {
            scantag::recording::ReplaySource::open(
                std::path::Path::new(&format!("{dir}/{size}-s{i}.mcap")),
                false,
            )
            .unwrap()
        })
        .collect();
    let bx = Aabb::try_new([-1.0, -1.0, -1.2], [1.0, 1.0, 1.2]).unwrap();
    let mut t = [0f64; 5];
    let mut n = 0;
    let mut counts = [0usize; 4];
    loop {
        let mut pts = Vec::new();
        for (s, e) in srcs.iter_mut().zip(&exts) {
            let Ok(Some(mut f)) = s.next_frame() else {
                break;
            };
            scantag::sensor::extrinsic::transform_points(e, &mut f.cloud.points);
            pts.extend(f.cloud.points);
        }
        let cloud = scantag::cloud::PointCloud::from_points(pts);
        let b = Instant::now();
        let c0 = remove_non_finite(&cloud);
        let c1 = crop_aabb(&c0, &bx);
        let d = Instant::now();
        let c2 = voxel_downsample(&c1, voxel).unwrap();
        let e = Instant::now();
        let c3 = remove_statistical_outliers(
            &c2,
            OutlierParams {
                neighbors: 20,
                std_ratio: 2.0,
            },
        )
        .unwrap()
        .0;
        let g = Instant::now();
        let c4 = resample_random(&c3, 1024, 0).unwrap();
        let _ = normalize(&c4, Centering::default());
        let i = Instant::now();
        for (k, (x, y)) in [(b, d), (d, e), (e, g), (g, i)].iter().enumerate() {
            t[k] += (*y - *x).as_secs_f64() * 1e3;
        }
        counts[0] += cloud.len();
        counts[1] += c1.len();
        counts[2] += c2.len();
        counts[3] += c3.len();
        n += 1;
        if n == 100 {
            break;
        }
    }
    let names = ["finite+crop", "voxel", "outliers", "resample+norm"];
    for k in 0..4 {
        println!("{:14} {:.3} ms", names[k], t[k] / n as f64);
    }
    println!(
        "counts in/cropped/voxel/inliers {:?}",
        counts.map(|c| c / n)
    );
}
