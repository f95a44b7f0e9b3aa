//! Serial path throughput: decoding a DEPTH frame off the wire (COBS,
//! CRC-32, parse) and unprojecting it to points, for 320×240 and 640×400
//! images (a body-sized blob at 2.5 m, ~30 % of pixels valid, the rest 0).
//! Read frames/s as 1 / time; issue #5 needs 30 fps at 640×400 on one core.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use scantag::cloud::PointCloud;
use scantag::sensor::depth::{unproject_into, Intrinsics};
use scantag::sensor::protocol::{encode, Decoded, Decoder, DepthImage, Frame};

fn image(w: u16, h: u16) -> DepthImage {
    let (cw, ch) = (w as f32 / 2.0, h as f32 / 2.0);
    let depth = (0..h as usize)
        .flat_map(|v| (0..w as usize).map(move |u| (u, v)))
        .map(|(u, v)| {
            let (x, y) = ((u as f32 - cw) / cw, (v as f32 - ch) / ch);
            if x * x / 0.16 + y * y < 0.9 {
                (5000.0 + 300.0 * x + 200.0 * y) as u16
            } else {
                0
            }
        })
        .collect();
    DepthImage {
        seq: 1,
        device_time_us: 33_333,
        width: w,
        height: h,
        depth,
    }
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("serial_decode_unproject");
    for (w, h) in [(320u16, 240u16), (640, 400)] {
        let wire = encode(&Frame::Depth(image(w, h)));
        let k = Intrinsics {
            fx: w as f32 * 0.7,
            fy: w as f32 * 0.7,
            cx: w as f32 / 2.0,
            cy: h as f32 / 2.0,
            depth_scale_m: 0.0005,
        };
        let mut decoder = Decoder::default();
        let mut cloud = PointCloud::default();
        g.throughput(Throughput::Elements(1));
        g.bench_function(format!("{w}x{h}"), |b| {
            b.iter(|| {
                let mut n = 0;
                decoder.push(&wire, |d| {
                    if let Decoded::Frame(Frame::Depth(img)) = d {
                        unproject_into(&img, &k, &mut cloud);
                        n += cloud.len();
                    }
                });
                assert!(n > 0);
                n
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
