//! A small software rasteriser for contact sheets: orthographic views of
//! triangle meshes with a z-buffer and Lambert shading, tiled into one PNG.
//! Written here because the job is ~100 lines and a rendering engine would
//! be a heavy dependency for "let a person see the data is right".

use std::path::Path;

use super::TriangleMesh;
use crate::Result;

/// Which way a tile looks at its mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// Camera at −Y looking along +Y, Z up (Anny's front view).
    Front,
    /// Camera at +Z looking down, Y up (height fields).
    Top,
}

/// An RGB8 image.
#[derive(Debug, Clone)]
pub struct Image {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Row-major RGB.
    pub rgb: Vec<u8>,
}

impl Image {
    /// A blank image of one colour.
    pub fn new(width: usize, height: usize, background: [u8; 3]) -> Image {
        Image {
            width,
            height,
            rgb: background
                .iter()
                .copied()
                .cycle()
                .take(width * height * 3)
                .collect(),
        }
    }

    /// Writes a PNG atomically.
    ///
    /// # Errors
    /// [`crate::Error::Io`] naming the file.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        super::write_atomically(path, |w| {
            let mut enc = png::Encoder::new(w, self.width as u32, self.height as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut writer = enc.write_header().map_err(std::io::Error::other)?;
            writer
                .write_image_data(&self.rgb)
                .map_err(std::io::Error::other)?;
            writer.finish().map_err(std::io::Error::other)
        })
    }

    /// Renders `mesh` into the `size`×`size` tile at (`x0`, `y0`), fitted to
    /// the tile with a margin, tinted by `color`.
    pub fn draw_mesh(
        &mut self,
        mesh: &TriangleMesh,
        view: View,
        x0: usize,
        y0: usize,
        size: usize,
        color: [f32; 3],
    ) {
        // (u, v, depth) with u right, v up, depth towards the camera.
        let project = |p: [f32; 3]| match view {
            View::Front => [p[0], p[2], -p[1]],
            View::Top => [p[0], p[1], p[2]],
        };
        let pts: Vec<[f32; 3]> = mesh.vertices.iter().map(|&p| project(p)).collect();
        if pts.is_empty() {
            return;
        }
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in &pts {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-9);
        let scale = size as f32 * 0.9 / extent;
        let (cu, cv) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
        let to_px = |p: [f32; 3]| {
            [
                x0 as f32 + size as f32 / 2.0 + (p[0] - cu) * scale,
                y0 as f32 + size as f32 / 2.0 - (p[1] - cv) * scale,
                p[2],
            ]
        };
        let mut depth = vec![f32::NEG_INFINITY; size * size];
        for f in &mesh.faces {
            let (a, b, c) = (pts[f[0] as usize], pts[f[1] as usize], pts[f[2] as usize]);
            let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len == 0.0 {
                continue;
            }
            // Light from the camera, slightly from the upper left.
            let l = [-0.3f32, 0.4, 0.866];
            let shade = 0.25 + 0.75 * ((n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / len).abs();
            let (pa, pb, pc) = (to_px(a), to_px(b), to_px(c));
            let minx = pa[0].min(pb[0]).min(pc[0]).floor().max(x0 as f32) as usize;
            let maxx = pa[0]
                .max(pb[0])
                .max(pc[0])
                .ceil()
                .min((x0 + size - 1) as f32) as usize;
            let miny = pa[1].min(pb[1]).min(pc[1]).floor().max(y0 as f32) as usize;
            let maxy = pa[1]
                .max(pb[1])
                .max(pc[1])
                .ceil()
                .min((y0 + size - 1) as f32) as usize;
            let area = (pb[0] - pa[0]) * (pc[1] - pa[1]) - (pb[1] - pa[1]) * (pc[0] - pa[0]);
            if area.abs() < 1e-12 {
                continue;
            }
            for py in miny..=maxy {
                for px in minx..=maxx {
                    let (x, y) = (px as f32 + 0.5, py as f32 + 0.5);
                    let w0 = ((pb[0] - x) * (pc[1] - y) - (pb[1] - y) * (pc[0] - x)) / area;
                    let w1 = ((pc[0] - x) * (pa[1] - y) - (pc[1] - y) * (pa[0] - x)) / area;
                    let w2 = 1.0 - w0 - w1;
                    if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                        continue;
                    }
                    let z = w0 * pa[2] + w1 * pb[2] + w2 * pc[2];
                    let di = (py - y0) * size + (px - x0);
                    if z <= depth[di] || px >= self.width || py >= self.height {
                        continue;
                    }
                    depth[di] = z;
                    let o = (py * self.width + px) * 3;
                    for k in 0..3 {
                        self.rgb[o + k] = (255.0 * (shade * color[k]).clamp(0.0, 1.0)) as u8;
                    }
                }
            }
        }
    }

    /// Renders points as depth-shaded square splats into the `size`×`size`
    /// tile at (`x0`, `y0`), fitted to the tile: nearer points brighter
    /// ("colour denotes depth", as the paper's figures). `fit` fixes the
    /// projected extent (centre u, centre v, extent) so several tiles share
    /// one scale; `None` fits this cloud alone.
    #[allow(clippy::too_many_arguments)]
    pub fn draw_points(
        &mut self,
        points: &[[f32; 3]],
        view: View,
        x0: usize,
        y0: usize,
        size: usize,
        color: [f32; 3],
        fit: Option<[f32; 3]>,
    ) {
        let pts: Vec<[f32; 3]> = points.iter().map(|&p| project(view, p)).collect();
        if pts.is_empty() {
            return;
        }
        let [cu, cv, extent] = fit.unwrap_or_else(|| fit_of(points, view));
        let scale = size as f32 * 0.9 / extent.max(1e-9);
        let (dlo, dhi) = pts
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), p| {
                (a.min(p[2]), b.max(p[2]))
            });
        let r = (size / 90).max(1) as i64;
        let mut depth = vec![f32::NEG_INFINITY; size * size];
        for p in &pts {
            let px = (size as f32 / 2.0 + (p[0] - cu) * scale) as i64;
            let py = (size as f32 / 2.0 - (p[1] - cv) * scale) as i64;
            let shade = 0.35 + 0.65 * (p[2] - dlo) / (dhi - dlo).max(1e-9);
            for dy in -r..=r {
                for dx in -r..=r {
                    let (x, y) = (px + dx, py + dy);
                    if x < 0 || y < 0 || x >= size as i64 || y >= size as i64 {
                        continue;
                    }
                    let di = y as usize * size + x as usize;
                    let (gx, gy) = (x0 + x as usize, y0 + y as usize);
                    if p[2] <= depth[di] || gx >= self.width || gy >= self.height {
                        continue;
                    }
                    depth[di] = p[2];
                    let o = (gy * self.width + gx) * 3;
                    for k in 0..3 {
                        self.rgb[o + k] = (255.0 * (shade * color[k]).clamp(0.0, 1.0)) as u8;
                    }
                }
            }
        }
    }
}

/// (u, v, depth) with u right, v up, depth towards the camera.
fn project(view: View, p: [f32; 3]) -> [f32; 3] {
    match view {
        View::Front => [p[0], p[2], -p[1]],
        View::Top => [p[0], p[1], p[2]],
    }
}

/// The (centre u, centre v, extent) that fits `points` seen from `view`.
pub fn fit_of(points: &[[f32; 3]], view: View) -> [f32; 3] {
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for &p in points {
        let q = project(view, p);
        for a in 0..2 {
            lo[a] = lo[a].min(q[a]);
            hi[a] = hi[a].max(q[a]);
        }
    }
    [
        (lo[0] + hi[0]) / 2.0,
        (lo[1] + hi[1]) / 2.0,
        (hi[0] - lo[0]).max(hi[1] - lo[1]),
    ]
}
