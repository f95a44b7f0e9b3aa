//! OFF (Object File Format) meshes: `OFF`, counts, vertices, polygons
//! (fan-triangulated). `#` comments are allowed anywhere. The parser is
//! token-based, as the format does not tie values to lines.

use std::io::Write;
use std::path::Path;

use super::TriangleMesh;
use crate::error::Location;
use crate::{Error, Result};

/// Parses OFF text. `path` is used in messages only.
///
/// # Errors
/// [`Error::Parse`] with the line of the first bad or missing token.
pub fn parse_mesh(path: &Path, text: &str) -> Result<TriangleMesh> {
    let mut toks = text.lines().enumerate().flat_map(|(i, l)| {
        let l = l.split('#').next().unwrap_or("");
        l.split_ascii_whitespace().map(move |t| (i + 1, t))
    });
    let last_line = text.lines().count();
    let mut next = |what: &str| {
        toks.next().ok_or_else(|| {
            Error::parse(
                path,
                Location::Line(last_line),
                format!("file ends where {what} was expected (truncated?)"),
            )
        })
    };
    let (l, magic) = next("`OFF`")?;
    let mut first_count = None;
    if magic != "OFF" {
        // "OFF" may be glued to the counts' line only in a few writers; accept "OFF" prefix.
        if let Some(rest) = magic.strip_prefix("OFF") {
            if !rest.is_empty() {
                first_count = Some((l, rest));
            }
        } else {
            return Err(Error::parse(
                path,
                Location::Line(l),
                format!("expected `OFF`, found `{magic}`"),
            ));
        }
    }
    let mut count = |what: &str| -> Result<usize> {
        let (l, t) = match first_count.take() {
            Some(x) => x,
            None => next(what)?,
        };
        t.parse::<usize>().map_err(|_| {
            Error::parse(
                path,
                Location::Line(l),
                format!("{what}: `{t}` is not a count"),
            )
        })
    };
    let nv = count("vertex count")?;
    let nf = count("face count")?;
    let _ne = count("edge count")?;
    // Each vertex needs at least 6 bytes of text ("0 0 0\n"): bound allocation.
    if nv > text.len() / 6 + 1 || nf > text.len() / 8 + 1 {
        return Err(Error::parse(
            path,
            Location::Header,
            format!(
                "counts {nv} vertices / {nf} faces exceed what a {}-byte file can hold",
                text.len()
            ),
        ));
    }
    let mut mesh = TriangleMesh {
        vertices: Vec::with_capacity(nv),
        faces: Vec::with_capacity(nf),
    };
    let mut num = |what: String| -> Result<(usize, f64)> {
        let (l, t) = next(&what)?;
        t.parse::<f64>().map(|v| (l, v)).map_err(|_| {
            Error::parse(
                path,
                Location::Line(l),
                format!("{what}: `{t}` is not a number"),
            )
        })
    };
    for i in 0..nv {
        let (_, x) = num(format!("vertex {i} x"))?;
        let (_, y) = num(format!("vertex {i} y"))?;
        let (_, z) = num(format!("vertex {i} z"))?;
        mesh.vertices.push([x as f32, y as f32, z as f32]);
    }
    for i in 0..nf {
        let (l, k) = num(format!("face {i} vertex count"))?;
        if k < 3.0 || k.fract() != 0.0 || k > 1e6 {
            return Err(Error::parse(
                path,
                Location::Line(l),
                format!("face {i} has {k} vertices"),
            ));
        }
        let mut idx = Vec::with_capacity(k as usize);
        for _ in 0..k as usize {
            let (l, v) = num(format!("face {i} index"))?;
            if v < 0.0 || v.fract() != 0.0 || v as usize >= nv {
                return Err(Error::parse(
                    path,
                    Location::Line(l),
                    format!("face {i}: bad vertex index {v} (mesh has {nv})"),
                ));
            }
            idx.push(v as u32);
        }
        for j in 1..idx.len() - 1 {
            mesh.faces.push([idx[0], idx[j], idx[j + 1]]);
        }
    }
    Ok(mesh)
}

/// Writes a mesh as OFF.
///
/// # Errors
/// Whatever the writer returns.
pub fn write<W: Write + ?Sized>(w: &mut W, mesh: &TriangleMesh) -> std::io::Result<()> {
    writeln!(w, "OFF\n{} {} 0", mesh.vertices.len(), mesh.faces.len())?;
    for v in &mesh.vertices {
        writeln!(w, "{} {} {}", v[0], v[1], v[2])?;
    }
    for f in &mesh.faces {
        writeln!(w, "3 {} {} {}", f[0], f[1], f[2])?;
    }
    Ok(())
}
