//! The crate's import graph has no cycle (#15): neither between top-level
//! modules (`sensor` ↔ `recording` was one) nor between the files of one
//! module (`train::vae` ↔ `train::validation` was one). Read from the
//! sources: every `crate::a::b` and `super::b` path outside `#[cfg(test)]`
//! modules, resolved to the file that defines it, at the depth of
//! `module::file`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Module path (e.g. `["sensor", "serial"]`) → source text.
fn modules() -> BTreeMap<Vec<String>, String> {
    fn walk(dir: &Path, prefix: &[String], out: &mut BTreeMap<Vec<String>, String>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_stem().unwrap().to_string_lossy().into_owned();
            if p.is_dir() {
                let mut next = prefix.to_vec();
                next.push(name);
                walk(&p, &next, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let mut m = prefix.to_vec();
                if !matches!(name.as_str(), "mod" | "lib" | "main") {
                    m.push(name);
                }
                let text = std::fs::read_to_string(&p).unwrap();
                out.insert(m, text);
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(&Path::new(ROOT).join("src"), &[], &mut out);
    out
}

/// `crate::…` / `super::…` paths in code (comments and test modules dropped).
fn paths(text: &str) -> Vec<(bool, Vec<String>)> {
    let code: String = text
        .split("#[cfg(test)]\nmod tests")
        .next()
        .unwrap_or("")
        .lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n");
    let mut out = Vec::new();
    for (is_crate, key) in [(true, "crate::"), (false, "super::")] {
        let mut rest = code.as_str();
        while let Some(i) = rest.find(key) {
            let before = rest[..i].chars().last();
            rest = &rest[i + key.len()..];
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                continue;
            }
            let mut segs = Vec::new();
            let mut s = rest;
            loop {
                let n = s
                    .find(|c: char| !(c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'))
                    .unwrap_or(s.len());
                if n == 0 {
                    break;
                }
                segs.push(s[..n].to_string());
                match s[n..].strip_prefix("::") {
                    Some(t) => s = t,
                    None => break,
                }
            }
            out.push((is_crate, segs));
        }
    }
    out
}

/// The import graph at `depth` (1: top-level modules, 2: `module::file`).
fn graph(depth: usize) -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let mods = modules();
    let resolve = |p: &[String]| -> Option<Vec<String>> {
        (1..=p.len())
            .rev()
            .map(|n| p[..n].to_vec())
            .find(|m| mods.contains_key(m))
    };
    let mut g: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for (m, text) in &mods {
        for (is_crate, segs) in paths(text) {
            let mut full = if is_crate {
                Vec::new()
            } else {
                m[..m.len().saturating_sub(1)].to_vec()
            };
            full.extend(segs);
            let Some(target) = resolve(&full) else {
                continue;
            };
            let (a, b) = (
                m[..m.len().min(depth)].to_vec(),
                target[..target.len().min(depth)].to_vec(),
            );
            if a != b && !a.is_empty() && !b.is_empty() {
                g.entry(a).or_default().insert(b);
            }
        }
    }
    g
}

/// A cycle through `start`, if any (depth-first search).
fn cycle_from(
    g: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
    start: &Vec<String>,
) -> Option<Vec<Vec<String>>> {
    let mut stack = vec![(start.clone(), vec![start.clone()])];
    let mut seen = BTreeSet::new();
    while let Some((v, path)) = stack.pop() {
        for w in g.get(&v).into_iter().flatten() {
            if w == start {
                return Some(path.clone());
            }
            if seen.insert(w.clone()) {
                let mut p = path.clone();
                p.push(w.clone());
                stack.push((w.clone(), p));
            }
        }
    }
    None
}

#[test]
fn no_module_imports_itself_through_others() {
    let g = graph(2);
    // The graph is real: the pipeline uses the sensors and recordings.
    let pipeline_sources = vec!["pipeline".to_string(), "sources".to_string()];
    for dep in [vec!["sensor".to_string()], vec!["recording".to_string()]] {
        let hit = g
            .get(&pipeline_sources)
            .is_some_and(|d| d.iter().any(|x| x.starts_with(&dep)));
        assert!(hit, "pipeline::sources → {dep:?} not seen: {g:?}");
    }
    for depth in [1, 2] {
        let g = graph(depth);
        let cycles: Vec<String> = g
            .keys()
            .filter_map(|m| cycle_from(&g, m))
            .map(|c| {
                c.iter()
                    .map(|m| m.join("::"))
                    .collect::<Vec<_>>()
                    .join(" → ")
            })
            .collect();
        assert!(
            cycles.is_empty(),
            "import cycles at depth {depth}: {cycles:#?}"
        );
    }
}

#[test]
fn the_reader_sees_through_comments_and_finds_super_paths() {
    let p = paths("use super::a::b; // crate::x\nfn f() { crate::y::z(); my_crate::q(); }");
    assert_eq!(
        p,
        vec![
            (true, vec!["y".to_string(), "z".to_string()]),
            (false, vec!["a".to_string(), "b".to_string()]),
        ]
    );
}
