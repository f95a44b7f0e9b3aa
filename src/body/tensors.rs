//! Typed reads from a safetensors file: each tensor checked for dtype and
//! shape, converted to f64 / integer vectors, errors naming the tensor.

use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::error::Location;
use crate::{Error, Result};

/// A loaded safetensors buffer with its path, for error messages.
pub(crate) struct TensorFile<'a> {
    pub path: &'a Path,
    pub st: SafeTensors<'a>,
}

impl<'a> TensorFile<'a> {
    pub fn parse(path: &'a Path, bytes: &'a [u8]) -> Result<Self> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| {
            Error::parse(
                path,
                Location::Header,
                format!("not a safetensors file: {e}"),
            )
        })?;
        Ok(TensorFile { path, st })
    }

    fn err(&self, name: &str, msg: String) -> Error {
        Error::parse(
            self.path,
            Location::Header,
            format!("tensor `{name}`: {msg}"),
        )
    }

    /// Whether a tensor exists.
    pub fn has(&self, name: &str) -> bool {
        self.st.tensor(name).is_ok()
    }

    /// A float tensor (f32 or f64) of exactly `shape`, as f64, row-major.
    pub fn f64s(&self, name: &str, shape: &[usize]) -> Result<Vec<f64>> {
        let t = self
            .st
            .tensor(name)
            .map_err(|_| self.err(name, "missing".into()))?;
        if t.shape() != shape {
            return Err(self.err(name, format!("shape {:?}, expected {:?}", t.shape(), shape)));
        }
        let d = t.data();
        Ok(match t.dtype() {
            Dtype::F32 => d
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            Dtype::F64 => d
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            other => return Err(self.err(name, format!("dtype {other:?}, expected F32 or F64"))),
        })
    }

    /// An integer tensor (i64 or i32) of exactly `shape`, row-major.
    pub fn i64s(&self, name: &str, shape: &[usize]) -> Result<Vec<i64>> {
        let t = self
            .st
            .tensor(name)
            .map_err(|_| self.err(name, "missing".into()))?;
        if t.shape() != shape {
            return Err(self.err(name, format!("shape {:?}, expected {:?}", t.shape(), shape)));
        }
        let d = t.data();
        Ok(match t.dtype() {
            Dtype::I64 => d
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            Dtype::I32 => d
                .chunks_exact(4)
                .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as i64)
                .collect(),
            other => return Err(self.err(name, format!("dtype {other:?}, expected I64 or I32"))),
        })
    }

    /// The shape of a tensor.
    pub fn shape(&self, name: &str) -> Result<Vec<usize>> {
        self.st
            .tensor(name)
            .map(|t| t.shape().to_vec())
            .map_err(|_| self.err(name, "missing".into()))
    }
}

/// Reads the JSON-string metadata of a safetensors buffer.
pub(crate) fn metadata(
    path: &Path,
    bytes: &[u8],
) -> Result<std::collections::HashMap<String, String>> {
    let (_, meta) = SafeTensors::read_metadata(bytes)
        .map_err(|e| Error::parse(path, Location::Header, format!("safetensors header: {e}")))?;
    Ok(meta.metadata().clone().unwrap_or_default())
}
