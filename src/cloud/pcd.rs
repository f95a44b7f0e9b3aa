//! PCD (Point Cloud Library format) reader and writer: `DATA ascii`,
//! `binary` and `binary_compressed` (LZF, column-major) on read; ascii and
//! binary on write. Fields `x y z` are required; `normal_x/y/z` and a packed
//! `rgb`/`rgba` are read when present; every other field is skipped.

use std::io::Write;
use std::path::Path;

use super::PointCloud;
use crate::error::Location;
use crate::{Error, Result};

/// PCD body encoding for [`write()`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    /// Text.
    Ascii,
    /// Packed little-endian rows.
    Binary,
}

#[derive(Debug, Clone)]
struct Field {
    name: String,
    size: usize,
    ty: u8,
    count: usize,
}

/// One value of a field; `None` for a TYPE/SIZE pair PCL does not define or
/// a slice shorter than `size`.
fn read_value(b: &[u8], size: usize, ty: u8) -> Option<f64> {
    let b = b.get(..size)?;
    Some(match (ty, size) {
        (b'F', 4) => f32::from_le_bytes(b[..4].try_into().ok()?) as f64,
        (b'F', 8) => f64::from_le_bytes(b[..8].try_into().ok()?),
        (b'I', 1) => b[0] as i8 as f64,
        (b'I', 2) => i16::from_le_bytes(b[..2].try_into().ok()?) as f64,
        (b'I', 4) => i32::from_le_bytes(b[..4].try_into().ok()?) as f64,
        (b'I', 8) => i64::from_le_bytes(b[..8].try_into().ok()?) as f64,
        (b'U', 1) => b[0] as f64,
        (b'U', 2) => u16::from_le_bytes(b[..2].try_into().ok()?) as f64,
        (b'U', 4) => u32::from_le_bytes(b[..4].try_into().ok()?) as f64,
        (b'U', 8) => u64::from_le_bytes(b[..8].try_into().ok()?) as f64,
        _ => return None,
    })
}

fn unpack_rgb(bits: u32) -> [f32; 3] {
    [
        ((bits >> 16) & 0xff) as f32 / 255.0,
        ((bits >> 8) & 0xff) as f32 / 255.0,
        (bits & 0xff) as f32 / 255.0,
    ]
}

/// Most bytes LZF can produce per input byte: a 3-byte back-reference
/// expands to at most 264 bytes.
const LZF_MAX_RATIO: usize = 88;

/// LZF decompression (the codec PCL uses for `binary_compressed`).
/// Hand-written: ~30 lines, and the `lzf` crate binds C. Refuses an
/// `out_len` the input cannot expand to before reserving it (a 200-byte
/// header used to reserve 4 GiB, #14).
fn lzf_decompress(input: &[u8], out_len: usize) -> std::result::Result<Vec<u8>, String> {
    if out_len > input.len().saturating_mul(LZF_MAX_RATIO) {
        return Err(format!(
            "{} compressed bytes cannot expand to the {out_len} promised",
            input.len()
        ));
    }
    let mut out = Vec::with_capacity(out_len);
    let mut i = 0;
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            let n = ctrl + 1;
            if i + n > input.len() || out.len() + n > out_len {
                return Err("literal run past the end".into());
            }
            out.extend_from_slice(&input[i..i + n]);
            i += n;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(i).ok_or("truncated back-reference")? as usize;
                i += 1;
            }
            len += 2;
            let lo = *input.get(i).ok_or("truncated back-reference")? as usize;
            i += 1;
            let back = ((ctrl & 0x1f) << 8) + lo + 1;
            if back > out.len() || out.len() + len > out_len {
                return Err("back-reference out of range".into());
            }
            let start = out.len() - back;
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() != out_len {
        return Err(format!(
            "decompressed {} bytes, expected {out_len}",
            out.len()
        ));
    }
    Ok(out)
}

/// The packed colour bits of an ascii `rgb`/`rgba` token. PCL writes a TYPE
/// F colour as the decimal of its uint32 bits (`pcd_io.cpp`, `writeASCII`)
/// and reads it back the same way; Open3D and older writers print the float
/// itself (a tiny or NaN-pattern value, never a bare integer of 10 digits).
/// A token of digits only is therefore PCL's uint32; anything else is parsed
/// as the f32 whose bits are the colour (as f32 itself: going through f64
/// could round the pattern).
fn ascii_packed_rgb(token: &str, ty: u8) -> u32 {
    if ty != b'F' || token.bytes().all(|b| b.is_ascii_digit()) {
        return token
            .parse::<u64>()
            .ok()
            .or_else(|| token.parse::<f64>().ok().map(|v| v as u64))
            .map_or(0, |v| v as u32);
    }
    token.parse::<f32>().map(f32::to_bits).unwrap_or(0)
}

/// Parses PCD bytes. `path` is used in messages only.
///
/// # Errors
/// [`Error::Parse`] naming the header line or the byte/line of the body
/// where the problem is; [`Error::UnsupportedFormat`] for field types we
/// cannot read.
pub fn parse_cloud(path: &Path, bytes: &[u8]) -> Result<PointCloud> {
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut fields: Vec<String> = Vec::new();
    let mut sizes: Vec<usize> = Vec::new();
    let mut types: Vec<u8> = Vec::new();
    let mut counts: Vec<usize> = Vec::new();
    let (mut width, mut height, mut points) = (None, None, None);
    let data;
    let perr = |l: usize, m: String| Error::parse(path, Location::Line(l), m);
    loop {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|e| pos + e)
            .ok_or_else(|| Error::parse(path, Location::Header, "file ends before `DATA`"))?;
        line_no += 1;
        let line = std::str::from_utf8(&bytes[pos..end])
            .map_err(|_| perr(line_no, "header is not text".into()))?
            .trim();
        pos = end + 1;
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut w = line.split_whitespace();
        let key = w.next().unwrap_or("");
        let rest: Vec<&str> = w.collect();
        let nums = |l: usize| -> Result<Vec<usize>> {
            rest.iter()
                .map(|s| {
                    s.parse::<usize>()
                        .map_err(|_| perr(l, format!("`{key}`: `{s}` is not a count")))
                })
                .collect()
        };
        match key {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => fields = rest.iter().map(|s| s.to_string()).collect(),
            "SIZE" => sizes = nums(line_no)?,
            "TYPE" => {
                types = rest
                    .iter()
                    .map(|s| match *s {
                        "F" | "I" | "U" => Ok(s.as_bytes()[0]),
                        _ => Err(perr(line_no, format!("unknown TYPE `{s}`"))),
                    })
                    .collect::<Result<_>>()?
            }
            "COUNT" => counts = nums(line_no)?,
            "WIDTH" => width = nums(line_no)?.first().copied(),
            "HEIGHT" => height = nums(line_no)?.first().copied(),
            "POINTS" => points = nums(line_no)?.first().copied(),
            "DATA" => {
                data = rest.first().map(|s| s.to_string()).unwrap_or_default();
                break;
            }
            other => return Err(perr(line_no, format!("unknown header keyword `{other}`"))),
        }
    }
    if counts.is_empty() {
        counts = vec![1; fields.len()];
    }
    if fields.is_empty()
        || sizes.len() != fields.len()
        || types.len() != fields.len()
        || counts.len() != fields.len()
    {
        return Err(Error::parse(
            path,
            Location::Header,
            format!(
                "FIELDS/SIZE/TYPE/COUNT lengths differ ({}/{}/{}/{})",
                fields.len(),
                sizes.len(),
                types.len(),
                counts.len()
            ),
        ));
    }
    let fields: Vec<Field> = (0..fields.len())
        .map(|i| Field {
            name: fields[i].clone(),
            size: sizes[i],
            ty: types[i],
            count: counts[i],
        })
        .collect();
    for f in &fields {
        if f.count == 0 {
            return Err(Error::parse(
                path,
                Location::Header,
                format!("field `{}` has COUNT 0 (PCL needs 1 or more)", f.name),
            ));
        }
        if read_value(&[0u8; 8], f.size, f.ty).is_none() {
            return Err(Error::UnsupportedFormat {
                path: path.into(),
                message: format!(
                    "field `{}` has TYPE {} SIZE {}",
                    f.name, f.ty as char, f.size
                ),
            });
        }
    }
    let n = match (points, width, height) {
        (Some(p), _, _) => p,
        (None, Some(w), Some(h)) => w.saturating_mul(h),
        _ => {
            return Err(Error::parse(
                path,
                Location::Header,
                "neither POINTS nor WIDTH×HEIGHT",
            ))
        }
    };
    if let (Some(p), Some(w), Some(h)) = (points, width, height) {
        if w.checked_mul(h) != Some(p) {
            return Err(Error::parse(
                path,
                Location::Header,
                format!("POINTS {p} differs from WIDTH×HEIGHT {w}×{h}"),
            ));
        }
    }
    let find = |name: &str| fields.iter().position(|f| f.name == name);
    let xyz = match (find("x"), find("y"), find("z")) {
        (Some(x), Some(y), Some(z)) => [x, y, z],
        _ => {
            return Err(Error::parse(
                path,
                Location::Header,
                "FIELDS lacks one of x, y, z",
            ))
        }
    };
    let normal = match (find("normal_x"), find("normal_y"), find("normal_z")) {
        (Some(x), Some(y), Some(z)) => Some([x, y, z]),
        _ => None,
    };
    let rgb = find("rgb").or_else(|| find("rgba"));
    if let Some(r) = rgb {
        if fields[r].size != 4 {
            return Err(Error::parse(
                path,
                Location::Header,
                format!(
                    "field `{}` has SIZE {}; PCL packs a colour in 4 bytes",
                    fields[r].name, fields[r].size
                ),
            ));
        }
    }
    // Offsets of each field's first component within a row.
    // COUNT comes from the file: bound the row by the file before any
    // arithmetic can overflow or `vals` below is allocated (#14).
    let mut offsets = Vec::with_capacity(fields.len());
    let mut row = 0usize;
    let mut values_per_row = 0usize;
    for f in &fields {
        offsets.push(row);
        row = f
            .size
            .checked_mul(f.count)
            .and_then(|b| row.checked_add(b))
            .filter(|&r| r <= bytes.len())
            .ok_or_else(|| {
                Error::parse(
                    path,
                    Location::Header,
                    format!(
                        "field `{}` (SIZE {} COUNT {}) cannot fit in a {}-byte file",
                        f.name,
                        f.size,
                        f.count,
                        bytes.len()
                    ),
                )
            })?;
        values_per_row += f.count;
    }
    let mut col_index = Vec::with_capacity(fields.len());
    let mut acc = 0;
    for f in &fields {
        col_index.push(acc);
        acc += f.count;
    }

    let mut cloud = PointCloud::default();
    let mut normals = Vec::new();
    let mut colors = Vec::new();
    let mut push_row = |get: &dyn Fn(usize) -> f64, raw_rgb: Option<u32>| {
        cloud
            .points
            .push([get(xyz[0]) as f32, get(xyz[1]) as f32, get(xyz[2]) as f32]);
        if let Some(nm) = normal {
            normals.push([get(nm[0]) as f32, get(nm[1]) as f32, get(nm[2]) as f32]);
        }
        if let Some(bits) = raw_rgb {
            colors.push(unpack_rgb(bits));
        }
    };
    match data.as_str() {
        "ascii" => {
            let body = std::str::from_utf8(&bytes[pos..]).map_err(|_| {
                Error::parse(path, Location::Byte(pos as u64), "ascii body is not UTF-8")
            })?;
            let mut lines = body
                .lines()
                .enumerate()
                .map(|(i, l)| (i + line_no + 1, l))
                .filter(|(_, l)| !l.trim().is_empty());
            let mut vals = vec![0f64; values_per_row];
            for i in 0..n {
                let (ln, line) = lines.next().ok_or_else(|| {
                    Error::parse(
                        path,
                        Location::Element {
                            kind: "point",
                            index: i,
                        },
                        format!("file ends after {i} of {n} points (truncated?)"),
                    )
                })?;
                let toks: Vec<&str> = line.split_ascii_whitespace().collect();
                if toks.len() != values_per_row {
                    return Err(perr(
                        ln,
                        format!("{} values, expected {values_per_row}", toks.len()),
                    ));
                }
                let mut raw = None;
                for (k, t) in toks.iter().enumerate() {
                    vals[k] = t
                        .parse::<f64>()
                        .map_err(|_| perr(ln, format!("`{t}` is not a number")))?;
                }
                if let Some(r) = rgb {
                    raw = Some(ascii_packed_rgb(toks[col_index[r]], fields[r].ty));
                }
                push_row(&|f| vals[col_index[f]], raw);
            }
        }
        "binary" => {
            let need = n.saturating_mul(row);
            if bytes.len() - pos < need {
                return Err(Error::parse(
                    path,
                    Location::Byte(pos as u64),
                    format!(
                        "binary body has {} bytes, {n} points of {row} bytes need {need} (truncated?)",
                        bytes.len() - pos
                    ),
                ));
            }
            for i in 0..n {
                let r = &bytes[pos + i * row..pos + (i + 1) * row];
                let get = |f: usize| {
                    read_value(&r[offsets[f]..], fields[f].size, fields[f].ty).unwrap_or(f64::NAN)
                };
                let raw = rgb.map(|f| {
                    u32::from_le_bytes([
                        r[offsets[f]],
                        r[offsets[f] + 1],
                        r[offsets[f] + 2],
                        r[offsets[f] + 3],
                    ])
                });
                push_row(&get, raw);
            }
        }
        "binary_compressed" => {
            let hdr = bytes.get(pos..pos + 8).ok_or_else(|| {
                Error::parse(path, Location::Byte(pos as u64), "missing compressed sizes")
            })?;
            let csize = u32::from_le_bytes([hdr[0], hdr[1], hdr[2], hdr[3]]) as usize;
            let usize_ = u32::from_le_bytes([hdr[4], hdr[5], hdr[6], hdr[7]]) as usize;
            if usize_ != n.saturating_mul(row) {
                return Err(Error::parse(
                    path,
                    Location::Byte(pos as u64 + 4),
                    format!("uncompressed size {usize_} differs from {n} points × {row} bytes"),
                ));
            }
            let comp = bytes.get(pos + 8..pos + 8 + csize).ok_or_else(|| {
                Error::parse(
                    path,
                    Location::Byte(pos as u64 + 8),
                    "compressed body truncated",
                )
            })?;
            let raw = lzf_decompress(comp, usize_).map_err(|m| {
                Error::parse(path, Location::Byte(pos as u64 + 8), format!("LZF: {m}"))
            })?;
            // Column-major: each field's values for all points, field after field.
            let col_start: Vec<usize> = offsets.iter().map(|&o| o * n).collect();
            for i in 0..n {
                let get = |f: usize| {
                    let s = col_start[f] + i * fields[f].size * fields[f].count;
                    read_value(&raw[s..], fields[f].size, fields[f].ty).unwrap_or(f64::NAN)
                };
                let rawc = rgb.map(|f| {
                    let s = col_start[f] + i * fields[f].size * fields[f].count;
                    u32::from_le_bytes([raw[s], raw[s + 1], raw[s + 2], raw[s + 3]])
                });
                push_row(&get, rawc);
            }
        }
        other => {
            return Err(Error::parse(
                path,
                Location::Line(line_no),
                format!("unknown DATA `{other}`"),
            ));
        }
    }
    if normal.is_some() {
        cloud.normals = Some(normals);
    }
    if rgb.is_some() {
        cloud.colors = Some(colors);
    }
    Ok(cloud)
}

/// Writes a cloud as PCD v0.7 (`x y z`, then `normal_x normal_y normal_z`
/// and a packed `rgb` float when present).
///
/// # Errors
/// Whatever the writer returns.
pub fn write<W: Write + ?Sized>(
    w: &mut W,
    cloud: &PointCloud,
    encoding: PcdEncoding,
) -> std::io::Result<()> {
    let mut fields = vec!["x", "y", "z"];
    if cloud.normals.is_some() {
        fields.extend(["normal_x", "normal_y", "normal_z"]);
    }
    if cloud.colors.is_some() {
        fields.push("rgb");
    }
    let k = fields.len();
    writeln!(
        w,
        "# .PCD v0.7 - Point Cloud Data file format (written by scantag)"
    )?;
    writeln!(w, "VERSION 0.7\nFIELDS {}", fields.join(" "))?;
    writeln!(w, "SIZE {}", vec!["4"; k].join(" "))?;
    writeln!(w, "TYPE {}", vec!["F"; k].join(" "))?;
    writeln!(w, "COUNT {}", vec!["1"; k].join(" "))?;
    writeln!(
        w,
        "WIDTH {}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0",
        cloud.len()
    )?;
    writeln!(w, "POINTS {}", cloud.len())?;
    writeln!(
        w,
        "DATA {}",
        if encoding == PcdEncoding::Ascii {
            "ascii"
        } else {
            "binary"
        }
    )?;
    let to_u8 = |c: f32| (c.clamp(0.0, 1.0) * 255.0).round() as u32;
    for i in 0..cloud.len() {
        let mut row: Vec<f32> = cloud.points[i].to_vec();
        if let Some(n) = &cloud.normals {
            row.extend_from_slice(&n[i]);
        }
        let rgb = cloud.colors.as_ref().map(|c| {
            let c = c[i];
            f32::from_bits((to_u8(c[0]) << 16) | (to_u8(c[1]) << 8) | to_u8(c[2]))
        });
        if let Some(v) = rgb {
            row.push(v);
        }
        match encoding {
            PcdEncoding::Ascii => {
                let mut s: Vec<String> = row.iter().map(|v| v.to_string()).collect();
                if let Some(v) = rgb {
                    // PCL writes the packed colour as its float's bits in ascii too;
                    // print it exactly (the bits may be a NaN/denormal pattern).
                    if let Some(last) = s.last_mut() {
                        *last = format!("{:e}", v);
                    }
                }
                writeln!(w, "{}", s.join(" "))?;
            }
            PcdEncoding::Binary => {
                for v in row {
                    w.write_all(&v.to_le_bytes())?;
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lzf_literal_and_backref() {
        // "abcabcabc": literal "abc" then a back-reference of length 6, offset 3.
        let comp = [2u8, b'a', b'b', b'c', (4 << 5) as u8, 2];
        assert_eq!(lzf_decompress(&comp, 9).unwrap_or_default(), b"abcabcabc");
        assert!(lzf_decompress(&comp, 8).is_err());
        assert!(lzf_decompress(&[0x20, 9], 4).is_err());
    }
}
