//! Wavefront OBJ meshes, read with `tobj` (triangulated, single index) and
//! written as plain `v`/`f` lines.

use std::io::Write;
use std::path::Path;

use super::TriangleMesh;
use crate::{Error, Result};

/// Reads every model of an OBJ file into one mesh (indices offset per
/// model). Materials are ignored, and `mtllib` lines are never followed: a
/// mesh file must not make us read any other file (`mtllib /dev/zero` once
/// took 23 GB, #14).
///
/// # Errors
/// [`Error::Io`] when the file cannot be read (or is a device, or over
/// [`super::io::MAX_INPUT_BYTES`]); [`Error::Parse`] naming the file when
/// `tobj` rejects it, or a face index is out of range.
pub fn read_mesh(path: &Path) -> Result<TriangleMesh> {
    let bytes = super::io::read_input(path, super::io::MAX_INPUT_BYTES)?;
    parse_mesh(path, &bytes)
}

/// Parses OBJ bytes into one mesh, as [`read_mesh`]; `path` names the
/// source in errors.
///
/// # Errors
/// As [`read_mesh`], without the I/O.
pub fn parse_mesh(path: &Path, bytes: &[u8]) -> Result<TriangleMesh> {
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ignore_points: true,
        ignore_lines: true,
    };
    let no_materials = |_: &Path| -> tobj::MTLLoadResult { Err(tobj::LoadError::OpenFileFailed) };
    let positions_only = positions_only(bytes);
    let mut reader = positions_only.as_slice();
    let (models, _materials) = tobj::load_obj_buf(&mut reader, &opts, no_materials)
        .map_err(|e| Error::parse(path, crate::error::Location::Header, format!("OBJ: {e}")))?;
    let mut mesh = TriangleMesh::default();
    for m in models {
        let base = mesh.vertices.len() as u32;
        let pos = &m.mesh.positions;
        if pos.len() % 3 != 0 {
            return Err(Error::parse(
                path,
                crate::error::Location::Header,
                format!("model `{}` has a partial vertex", m.name),
            ));
        }
        mesh.vertices
            .extend(pos.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        mesh.faces.extend(
            m.mesh
                .indices
                .chunks_exact(3)
                .map(|c| [base + c[0], base + c[1], base + c[2]]),
        );
    }
    mesh.validate(path)?;
    Ok(mesh)
}

/// The OBJ text with every face corner reduced to its position index
/// (`f 1/2/3 …` → `f 1 …`). We read positions only, and tobj 4.0.5 checks
/// texture and normal indices with unchecked arithmetic (`vn * 3 + 2`): a
/// corner like `3/1/-3` panics inside it (found by tests/fuzz_parsers.rs,
/// #14). Without them it never looks at texture coordinates or normals.
fn positions_only(bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(bytes.len());
    for line in bytes.split_inclusive(|&b| b == b'\n') {
        let trimmed = line.trim_ascii_start();
        if !(trimmed.starts_with(b"f ") || trimmed.starts_with(b"f\t")) {
            out.extend_from_slice(line);
            continue;
        }
        out.push(b'f');
        for corner in trimmed[1..].split(|b| b.is_ascii_whitespace()) {
            if corner.is_empty() {
                continue;
            }
            let v = corner.split(|&b| b == b'/').next().unwrap_or(corner);
            out.push(b' ');
            out.extend_from_slice(v);
        }
        out.push(b'\n');
    }
    out
}

/// Writes a mesh as OBJ (1-based indices).
///
/// # Errors
/// Whatever the writer returns.
pub fn write<W: Write + ?Sized>(w: &mut W, mesh: &TriangleMesh) -> std::io::Result<()> {
    writeln!(w, "# written by scantag")?;
    for v in &mesh.vertices {
        writeln!(w, "v {} {} {}", v[0], v[1], v[2])?;
    }
    for f in &mesh.faces {
        writeln!(w, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1)?;
    }
    Ok(())
}
