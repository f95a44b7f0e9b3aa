//! The `key=value&…` query of a source URL, split the same way for every
//! scheme (`serial://`, `depthai://`, recordings), and the typed readings
//! of its values. A leaf: the source configs use it, it uses none of them.

use crate::{Error, Result};

/// The `key=value` pairs of a URL's query, in order: empty pieces are
/// skipped, a piece without `=` or a key given twice is an error.
///
/// # Errors
/// [`Error::InvalidParameter`] naming the piece or the key.
pub fn pairs(query: &str) -> Result<Vec<(&str, &str)>> {
    let mut pairs: Vec<(&str, &str)> = Vec::new();
    for kv in query.split('&').filter(|s| !s.is_empty()) {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| Error::invalid("source", format!("`{kv}` is not key=value")))?;
        if pairs.iter().any(|(seen, _)| *seen == k) {
            return Err(Error::invalid(
                "source",
                format!("option `{k}` is given twice"),
            ));
        }
        pairs.push((k, v));
    }
    Ok(pairs)
}

/// A finite number ≥ 0 (`positive`: > 0) given as option `k`.
///
/// # Errors
/// [`Error::InvalidParameter`] naming the option.
pub fn number(k: &str, v: &str, positive: bool) -> Result<f64> {
    v.parse::<f64>()
        .ok()
        .filter(|x| x.is_finite() && (*x > 0.0 || (!positive && *x == 0.0)))
        .ok_or_else(|| {
            let what = if positive { "positive" } else { "non-negative" };
            Error::invalid("source", format!("{k}=`{v}` is not a {what} number"))
        })
}

/// `0`/`1` (or `false`/`true`) given as option `k`.
///
/// # Errors
/// [`Error::InvalidParameter`] naming the option.
pub fn flag(k: &str, v: &str) -> Result<bool> {
    match v {
        "0" | "false" => Ok(false),
        "1" | "true" => Ok(true),
        _ => Err(Error::invalid("source", format!("{k}=`{v}` is not 0 or 1"))),
    }
}
