//! Small-multiple line plots of training curves, one panel per metric with
//! its name and range printed in a built-in 3×5 pixel font. Written here:
//! a plotting crate would pull in font rendering for a dozen labels.

use crate::cloud::render::Image;

const PANEL_W: usize = 300;
const PANEL_H: usize = 150;
const COLS: usize = 4;
const SCALE: usize = 2;

/// 3×5 glyphs, rows top to bottom, 3 bits each (MSB = left).
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [7, 4, 4, 4, 7],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [7, 4, 5, 5, 7],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 7],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [7, 5, 5, 5, 7],
        'P' => [7, 5, 7, 4, 4],
        'Q' => [7, 5, 5, 7, 1],
        'R' => [7, 5, 6, 5, 5],
        'S' => [7, 4, 7, 1, 7],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        '_' => [0, 0, 0, 0, 7],
        ':' => [0, 2, 0, 2, 0],
        _ => [0, 0, 0, 0, 0],
    }
}

fn put(img: &mut Image, x: usize, y: usize, c: [u8; 3]) {
    if x < img.width && y < img.height {
        let i = (y * img.width + x) * 3;
        img.rgb[i..i + 3].copy_from_slice(&c);
    }
}

/// Draws `text` with its top-left corner at (`x`, `y`).
pub fn text(img: &mut Image, x: usize, y: usize, s: &str, c: [u8; 3]) {
    for (k, ch) in s.chars().enumerate() {
        let g = glyph(ch);
        for (r, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    for dy in 0..SCALE {
                        for dx in 0..SCALE {
                            put(img, x + (k * 4 + col) * SCALE + dx, y + r * SCALE + dy, c);
                        }
                    }
                }
            }
        }
    }
}

fn line(img: &mut Image, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
    let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let (x, y) = (x0 + t * (x1 - x0), y0 + t * (y1 - y0));
        if x >= 0.0 && y >= 0.0 {
            put(img, x as usize, y as usize, c);
        }
    }
}

/// One panel per `(name, values by epoch)`, four to a row.
pub fn panels(series: &[(&str, Vec<f64>)]) -> Image {
    let rows = series.len().div_ceil(COLS).max(1);
    let mut img = Image::new(PANEL_W * COLS, PANEL_H * rows, [255, 255, 255]);
    for (k, (name, v)) in series.iter().enumerate() {
        let (ox, oy) = ((k % COLS) * PANEL_W, (k / COLS) * PANEL_H);
        let finite: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        text(&mut img, ox + 8, oy + 6, name, [0, 0, 0]);
        if finite.is_empty() {
            continue;
        }
        let last = finite[finite.len() - 1];
        text(
            &mut img,
            ox + 8,
            oy + 20,
            &format!("{last:.4e}  {lo:.2e}..{hi:.2e}"),
            [90, 90, 90],
        );
        let (px0, py0, pw, ph) = (ox + 10, oy + 36, PANEL_W - 20, PANEL_H - 46);
        for x in px0..px0 + pw {
            put(&mut img, x, py0 + ph, [180, 180, 180]);
        }
        for y in py0..py0 + ph {
            put(&mut img, px0, y, [180, 180, 180]);
        }
        let span = if hi > lo { hi - lo } else { 1.0 };
        let n = v.len();
        let xy = |i: usize, val: f64| {
            let x = px0 as f64
                + if n > 1 {
                    i as f64 / (n - 1) as f64
                } else {
                    0.5
                } * pw as f64;
            let y = (py0 + ph) as f64 - (val - lo) / span * ph as f64;
            (x, y)
        };
        let mut prev: Option<(f64, f64)> = None;
        for (i, &val) in v.iter().enumerate() {
            if !val.is_finite() {
                prev = None;
                continue;
            }
            let p = xy(i, val);
            if let Some(q) = prev {
                line(&mut img, q, p, [20, 90, 200]);
            } else {
                put(&mut img, p.0 as usize, p.1 as usize, [20, 90, 200]);
            }
            prev = Some(p);
        }
    }
    img
}
