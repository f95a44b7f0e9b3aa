//! File-format dispatch: pick the reader or writer from the extension, read
//! whole files (one `read` call, then parse from memory) and write
//! atomically.

use std::path::Path;

use super::{obj, off, pcd, ply, write_atomically, PointCloud, TriangleMesh};
use crate::{Error, Result};

/// A point-cloud or mesh file format, with its encoding where it has one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudFormat {
    /// PLY ascii.
    PlyAscii,
    /// PLY binary little-endian (the default for `.ply` output).
    PlyBinary,
    /// PCD ascii.
    PcdAscii,
    /// PCD binary (the default for `.pcd` output).
    PcdBinary,
    /// Wavefront OBJ (mesh).
    Obj,
    /// OFF (mesh).
    Off,
}

impl CloudFormat {
    /// The default format for a path's extension (binary where there is a choice).
    ///
    /// # Errors
    /// [`Error::UnsupportedFormat`] for an unknown or missing extension.
    pub fn from_path(path: &Path) -> Result<CloudFormat> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        Ok(match ext.as_str() {
            "ply" => CloudFormat::PlyBinary,
            "pcd" => CloudFormat::PcdBinary,
            "obj" => CloudFormat::Obj,
            "off" => CloudFormat::Off,
            _ => {
                return Err(Error::UnsupportedFormat {
                    path: path.into(),
                    message: format!("extension `{ext}` (expected ply, pcd, obj or off)"),
                })
            }
        })
    }

    /// Same format family with text encoding.
    pub fn ascii(self) -> CloudFormat {
        match self {
            CloudFormat::PlyBinary => CloudFormat::PlyAscii,
            CloudFormat::PcdBinary => CloudFormat::PcdAscii,
            other => other,
        }
    }
}

/// Largest input file read whole (clouds, meshes, recordings, galleries).
/// Far above any scan we handle (a 640×400 depth frame is 0.5 MB, a 10M-point
/// binary PLY 120 MB), and below what would take a small board's memory.
pub const MAX_INPUT_BYTES: u64 = 2 << 30;

/// Reads a whole input file, refusing what cannot be a file of ours before
/// allocating: devices (`/dev/zero` would never end, #14) and files over
/// `cap` bytes. FIFOs are read up to `cap`.
///
/// # Errors
/// [`Error::Io`] for a missing or unreadable path, a device, or a file over `cap`.
pub fn read_input(path: &Path, cap: u64) -> Result<Vec<u8>> {
    use std::io::Read;
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    let too_big = |n: u64| {
        Error::io(
            path,
            std::io::Error::other(format!("{n} bytes or more; inputs are capped at {cap}")),
        )
    };
    let ft = meta.file_type();
    if ft.is_dir() {
        return Err(Error::io(path, std::io::Error::other("is a directory")));
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_char_device() || ft.is_block_device() || ft.is_socket() {
            return Err(Error::io(
                path,
                std::io::Error::other("is a device or socket, not a file"),
            ));
        }
    }
    if ft.is_file() && meta.len() > cap {
        return Err(too_big(meta.len()));
    }
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut out = Vec::with_capacity(if ft.is_file() { meta.len() as usize } else { 0 });
    f.take(cap + 1)
        .read_to_end(&mut out)
        .map_err(|e| Error::io(path, e))?;
    if out.len() as u64 > cap {
        return Err(too_big(out.len() as u64));
    }
    Ok(out)
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    read_input(path, MAX_INPUT_BYTES)
}

fn read_text(path: &Path) -> Result<String> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes).map_err(|e| {
        Error::parse(
            path,
            crate::error::Location::Byte(e.utf8_error().valid_up_to() as u64),
            "not UTF-8 text",
        )
    })
}

/// Reads a point cloud from PLY or PCD; for OBJ and OFF meshes, their
/// vertices (use [`read_mesh`] + [`super::sample_surface`] for a surface
/// sample).
///
/// # Errors
/// [`Error::Io`], [`Error::Parse`] or [`Error::UnsupportedFormat`], each
/// naming the file.
pub fn read_cloud(path: &Path) -> Result<PointCloud> {
    match CloudFormat::from_path(path)? {
        CloudFormat::PlyAscii | CloudFormat::PlyBinary => {
            ply::parse_cloud(path, &read_bytes(path)?)
        }
        CloudFormat::PcdAscii | CloudFormat::PcdBinary => {
            pcd::parse_cloud(path, &read_bytes(path)?)
        }
        CloudFormat::Obj | CloudFormat::Off => {
            Ok(PointCloud::from_points(read_mesh(path)?.vertices))
        }
    }
}

/// Reads a triangle mesh from PLY (with a `face` element), OBJ or OFF.
///
/// # Errors
/// As [`read_cloud`]; PCD holds no faces and is refused.
pub fn read_mesh(path: &Path) -> Result<TriangleMesh> {
    match CloudFormat::from_path(path)? {
        CloudFormat::PlyAscii | CloudFormat::PlyBinary => ply::parse_mesh(path, &read_bytes(path)?),
        CloudFormat::Obj => obj::read_mesh(path),
        CloudFormat::Off => off::parse_mesh(path, &read_text(path)?),
        CloudFormat::PcdAscii | CloudFormat::PcdBinary => Err(Error::UnsupportedFormat {
            path: path.into(),
            message: "PCD files hold points, not meshes".into(),
        }),
    }
}

/// Writes a cloud atomically in `format`. OBJ and OFF get the points as
/// vertices without faces.
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn write_cloud(path: &Path, cloud: &PointCloud, format: CloudFormat) -> Result<()> {
    write_atomically(path, |w| match format {
        CloudFormat::PlyAscii => ply::write(w, cloud, &[], ply::PlyEncoding::Ascii),
        CloudFormat::PlyBinary => ply::write(w, cloud, &[], ply::PlyEncoding::BinaryLittleEndian),
        CloudFormat::PcdAscii => pcd::write(w, cloud, pcd::PcdEncoding::Ascii),
        CloudFormat::PcdBinary => pcd::write(w, cloud, pcd::PcdEncoding::Binary),
        CloudFormat::Obj => obj::write(
            w,
            &TriangleMesh {
                vertices: cloud.points.clone(),
                faces: vec![],
            },
        ),
        CloudFormat::Off => off::write(
            w,
            &TriangleMesh {
                vertices: cloud.points.clone(),
                faces: vec![],
            },
        ),
    })
}

/// Writes a mesh atomically in `format` (PLY, OBJ or OFF).
///
/// # Errors
/// [`Error::Io`]; [`Error::UnsupportedFormat`] for PCD.
pub fn write_mesh(path: &Path, mesh: &TriangleMesh, format: CloudFormat) -> Result<()> {
    let cloud = PointCloud::from_points(mesh.vertices.clone());
    match format {
        CloudFormat::PcdAscii | CloudFormat::PcdBinary => Err(Error::UnsupportedFormat {
            path: path.into(),
            message: "PCD files hold points, not meshes".into(),
        }),
        CloudFormat::PlyAscii => write_atomically(path, |w| {
            ply::write(w, &cloud, &mesh.faces, ply::PlyEncoding::Ascii)
        }),
        CloudFormat::PlyBinary => write_atomically(path, |w| {
            ply::write(w, &cloud, &mesh.faces, ply::PlyEncoding::BinaryLittleEndian)
        }),
        CloudFormat::Obj => write_atomically(path, |w| obj::write(w, mesh)),
        CloudFormat::Off => write_atomically(path, |w| off::write(w, mesh)),
    }
}
