//! Per-epoch training metrics: every loss term, written after each epoch
//! as `metrics.csv` and `metrics.json` (atomically) and plotted to
//! `metrics.png`, one panel per column.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::cloud::write_atomically;
use crate::error::{Error, Result};

/// A table of per-epoch values.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricsLog {
    /// Column names (after `epoch`).
    pub columns: Vec<String>,
    /// Rows: epoch (1-based) and one value per column. A value that is
    /// not a number (a column with nothing to measure in this run) is
    /// written as JSON `null` and read back as NaN, so such a log resumes.
    #[serde(deserialize_with = "rows_with_nulls")]
    pub rows: Vec<(usize, Vec<f64>)>,
}

fn rows_with_nulls<'de, D>(d: D) -> std::result::Result<Vec<(usize, Vec<f64>)>, D::Error>
where
    D: serde::Deserializer<'de>,
{
    let rows: Vec<(usize, Vec<Option<f64>>)> = Deserialize::deserialize(d)?;
    Ok(rows
        .into_iter()
        .map(|(e, v)| (e, v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect()))
        .collect())
}

impl MetricsLog {
    /// An empty log with these columns.
    pub fn new(columns: &[&str]) -> MetricsLog {
        MetricsLog {
            columns: columns.iter().map(|s| s.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    /// Reads `metrics.json` from `dir`, keeping rows up to `epochs`.
    ///
    /// A log written by another version of the run (columns added, renamed
    /// or dropped since, e.g. the AE's `test_*` held-out columns, now
    /// `val_*` on training-split bodies) is carried over by column name: a
    /// column the log lacks reads NaN in its earlier rows. When the log
    /// holds columns this run no longer writes, the file is first copied
    /// whole to `metrics.before-resume.json`, so nothing it recorded is
    /// lost when the resumed run rewrites it.
    ///
    /// # Errors
    /// When the file is unreadable, or the copy cannot be written.
    pub fn load(dir: &Path, columns: &[&str], epochs: usize) -> Result<MetricsLog> {
        let path = dir.join("metrics.json");
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let mut log: MetricsLog = serde_json::from_str(&text).map_err(|e| {
            Error::parse(&path, crate::error::Location::Line(e.line()), e.to_string())
        })?;
        if log.columns != columns {
            let dropped: Vec<&String> = log
                .columns
                .iter()
                .filter(|c| !columns.contains(&c.as_str()))
                .collect();
            if !dropped.is_empty() {
                let keep = dir.join("metrics.before-resume.json");
                write_atomically(&keep, |w| w.write_all(text.as_bytes()))?;
                tracing::warn!(
                    ?dropped,
                    kept = %keep.display(),
                    "the metrics log has columns this run no longer writes"
                );
            }
            log = log.by_name(columns);
        }
        log.rows.retain(|(e, _)| *e <= epochs);
        Ok(log)
    }

    /// The same rows under `columns`, matched by name (NaN where this log
    /// has no such column).
    fn by_name(&self, columns: &[&str]) -> MetricsLog {
        let at: Vec<Option<usize>> = columns
            .iter()
            .map(|c| self.columns.iter().position(|o| o == c))
            .collect();
        MetricsLog {
            columns: columns.iter().map(|s| s.to_string()).collect(),
            rows: self
                .rows
                .iter()
                .map(|(e, v)| {
                    let row = at
                        .iter()
                        .map(|i| i.and_then(|i| v.get(i).copied()).unwrap_or(f64::NAN))
                        .collect();
                    (*e, row)
                })
                .collect(),
        }
    }

    /// Appends a row.
    pub fn push(&mut self, epoch: usize, values: Vec<f64>) {
        self.rows.push((epoch, values));
    }

    /// The last row's value of `column`.
    pub fn last(&self, column: &str) -> Option<f64> {
        let i = self.columns.iter().position(|c| c == column)?;
        self.rows.last().and_then(|(_, v)| v.get(i).copied())
    }

    /// Writes `metrics.csv`, `metrics.json` and `metrics.png` into `dir`.
    ///
    /// # Errors
    /// [`Error::Io`] when a file cannot be written.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let mut csv = String::from("epoch");
        for c in &self.columns {
            csv.push(',');
            csv.push_str(c);
        }
        csv.push('\n');
        for (e, v) in &self.rows {
            csv.push_str(&e.to_string());
            for x in v {
                csv.push_str(&format!(",{x:.6e}"));
            }
            csv.push('\n');
        }
        write_atomically(&dir.join("metrics.csv"), |w| w.write_all(csv.as_bytes()))?;
        let json = serde_json::to_vec_pretty(self)
            .map_err(|e| Error::invalid("metrics", e.to_string()))?;
        write_atomically(&dir.join("metrics.json"), |w| w.write_all(&json))?;
        let series: Vec<(&str, Vec<f64>)> = self
            .columns
            .iter()
            .enumerate()
            .map(|(i, c)| {
                (
                    c.as_str(),
                    self.rows
                        .iter()
                        .map(|(_, v)| v.get(i).copied().unwrap_or(f64::NAN))
                        .collect(),
                )
            })
            .collect();
        crate::train::plot::panels(&series).write_png(&dir.join("metrics.png"))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_log_of_an_earlier_version_resumes_by_column_name_and_is_kept() {
        let d = tempfile::tempdir().unwrap();
        let mut old = MetricsLog::new(&["loss", "test_chamfer"]);
        old.push(1, vec![2.0, 0.5]);
        old.push(2, vec![1.0, 0.25]);
        old.push(3, vec![0.5, 0.2]);
        old.write(d.path()).unwrap();
        let original = std::fs::read_to_string(d.path().join("metrics.json")).unwrap();
        let log = MetricsLog::load(d.path(), &["loss", "val_chamfer"], 2).unwrap();
        assert_eq!(log.columns, vec!["loss", "val_chamfer"]);
        assert_eq!(log.rows.len(), 2);
        assert_eq!(log.rows[1].1[0], 1.0);
        assert!(log.rows[1].1[1].is_nan());
        // The dropped column's values survive in the copy.
        let kept = std::fs::read_to_string(d.path().join("metrics.before-resume.json")).unwrap();
        assert_eq!(kept, original);
        // The same columns: read as written, no copy needed.
        let d2 = tempfile::tempdir().unwrap();
        old.write(d2.path()).unwrap();
        let same = MetricsLog::load(d2.path(), &["loss", "test_chamfer"], 3).unwrap();
        assert_eq!(same, old);
        assert!(!d2.path().join("metrics.before-resume.json").exists());
    }
}
