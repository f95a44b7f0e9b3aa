//! People, not frames: the `person` space ([`super::Space::Person`]). A
//! gallery's entries are grouped by label, and a person is as far from a
//! query as the mean shape code (`z_I`) of their enrolled entries is. A
//! person enrolled in several poses leaks a little of each pose into each
//! frame's `z_I`; the mean cancels part of it, so the nearest mean names
//! people more often than the nearest frame does (validation people,
//! README "People, not frames": three seeds, both rules measured).
//!
//! A segment keeps, per label, the sum (f64, in key order) and count of
//! its entries' `z_I`, and indexes the means like any space (kd-tree or
//! flat, [`SpaceIndex`]). A query corrects the people the writes since
//! the base touched (a label in the recent segment, the delta or a
//! tombstone): the base's sum, plus the recent segment's, less the
//! tombstoned rows, plus the delta's live rows — O(recent labels, delta
//! and tombstones), whatever the size of the person — and takes every other
//! person from the base's index of means. Exact, as a gallery query is.
//!
//! [`people_by_mean`] is the slow, obvious twin: group, average, sort. It
//! is the test oracle and what `eval live` scores frames with. Both sum in
//! key order in f64, so their means agree to the bit unless a tombstone
//! was subtracted or a recent segment's sum added (then to f64
//! rounding).

use std::collections::HashMap;
use std::sync::Arc;

use super::hit::dist_sq;
use super::index::SpaceIndex;
use super::Entry;

/// A person's mean of `rows` (each `dim` wide), summed in order in f64.
pub fn mean_of<'a>(rows: impl IntoIterator<Item = &'a [f32]>, dim: usize) -> (Vec<f32>, usize) {
    let mut sum = vec![0.0f64; dim];
    let mut n = 0usize;
    for r in rows {
        for (s, v) in sum.iter_mut().zip(r) {
            *s += f64::from(*v);
        }
        n += 1;
    }
    let mean = sum
        .iter()
        .map(|s| if n == 0 { 0.0 } else { (s / n as f64) as f32 })
        .collect();
    (mean, n)
}

/// One person ranked against a query.
#[derive(Debug, Clone, PartialEq)]
pub struct Person {
    /// Their label.
    pub label: String,
    /// Squared distance from the query to their mean.
    pub dist_sq: f32,
    /// Live entries averaged.
    pub entries: usize,
}

/// Sorts nearest first, equal distances by label, and keeps `k`.
pub(super) fn rank(mut people: Vec<Person>, k: usize) -> Vec<Person> {
    people.sort_by(|a, b| {
        a.dist_sq
            .total_cmp(&b.dist_sq)
            .then_with(|| a.label.cmp(&b.label))
    });
    people.truncate(k);
    people
}

/// Each label's mean of `rows` (label, vector `dim` wide; in key order)
/// and how many rows it averages, in no particular order.
pub fn person_means<'a>(
    rows: impl IntoIterator<Item = (&'a str, &'a [f32])>,
    dim: usize,
) -> Vec<(&'a str, Vec<f32>, usize)> {
    let mut by_label: HashMap<&str, Vec<&[f32]>> = HashMap::new();
    for (label, v) in rows {
        by_label.entry(label).or_default().push(v);
    }
    by_label
        .into_iter()
        .map(|(label, vs)| {
            let (mean, n) = mean_of(vs, dim);
            (label, mean, n)
        })
        .collect()
}

/// The `k` of `means` ([`person_means`]) nearest to `q`, nearest first.
pub fn rank_means(means: &[(&str, Vec<f32>, usize)], q: &[f32], k: usize) -> Vec<Person> {
    let people = means
        .iter()
        .map(|(label, mean, n)| Person {
            label: (*label).to_string(),
            dist_sq: dist_sq(q, mean),
            entries: *n,
        })
        .collect();
    rank(people, k)
}

/// The `k` people whose mean of `rows` (label, vector; in key order) is
/// nearest to `q`, nearest first: the plain computation.
pub fn people_by_mean<'a>(
    rows: impl IntoIterator<Item = (&'a str, &'a [f32])>,
    q: &[f32],
    k: usize,
) -> Vec<Person> {
    rank_means(&person_means(rows, q.len()), q, k)
}

/// A segment's people: each label's sum and count of `z_I` (f64, summed
/// in key order) and mean, the means indexed.
pub struct SegmentPeople {
    /// Labels in order of their first row.
    pub(super) labels: Vec<Arc<str>>,
    /// Row of each label in `labels`.
    pub(super) row_of: HashMap<Arc<str>, usize>,
    /// Per label, `dim` sums.
    pub(super) sums: Vec<f64>,
    /// Per label, entries summed.
    pub(super) counts: Vec<usize>,
    /// Index over the means, one row per label.
    pub(super) means: SpaceIndex,
}

impl SegmentPeople {
    /// Groups `entries` (a segment's, in key order) by label and indexes
    /// the means of their `z_I` (`dim` wide).
    pub fn build(entries: &[Arc<Entry>], dim: usize) -> SegmentPeople {
        let mut labels: Vec<Arc<str>> = Vec::new();
        let mut row_of: HashMap<Arc<str>, usize> = HashMap::new();
        let mut sums: Vec<f64> = Vec::new();
        let mut counts: Vec<usize> = Vec::new();
        for e in entries {
            let row = match row_of.get(e.label.as_str()) {
                Some(&r) => r,
                None => {
                    let l: Arc<str> = Arc::from(e.label.as_str());
                    labels.push(l.clone());
                    row_of.insert(l, counts.len());
                    sums.resize(sums.len() + dim, 0.0);
                    counts.push(0);
                    counts.len() - 1
                }
            };
            for (s, v) in sums[row * dim..(row + 1) * dim]
                .iter_mut()
                .zip(&e.codes.z_i)
            {
                *s += f64::from(*v);
            }
            counts[row] += 1;
        }
        let mut flat = Vec::with_capacity(labels.len() * dim);
        for (row, &n) in counts.iter().enumerate() {
            flat.extend(
                sums[row * dim..(row + 1) * dim]
                    .iter()
                    .map(|s| (s / n as f64) as f32),
            );
        }
        SegmentPeople {
            labels,
            row_of,
            sums,
            counts,
            means: SpaceIndex::build(dim, flat),
        }
    }

    /// People in the segment.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// True when the segment holds nobody.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// A label's sums and count (`None` when the segment has none).
    pub(super) fn sum_of(&self, label: &str, dim: usize) -> Option<(&[f64], usize)> {
        let &row = self.row_of.get(label)?;
        Some((&self.sums[row * dim..(row + 1) * dim], self.counts[row]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two people, the analytic means: A = mean of (0,0), (2,0) = (1,0);
    /// B = (0,3). From (1,1): A at 1, B at 1 + 4 = 5 (squared).
    #[test]
    fn the_plain_ranking_is_the_analytic_one() {
        let rows: Vec<(&str, Vec<f32>)> = vec![
            ("A", vec![0.0, 0.0]),
            ("B", vec![0.0, 3.0]),
            ("A", vec![2.0, 0.0]),
        ];
        let p = people_by_mean(rows.iter().map(|(l, v)| (*l, v.as_slice())), &[1.0, 1.0], 5);
        assert_eq!(p.len(), 2);
        assert_eq!(
            (p[0].label.as_str(), p[0].dist_sq, p[0].entries),
            ("A", 1.0, 2)
        );
        assert_eq!(
            (p[1].label.as_str(), p[1].dist_sq, p[1].entries),
            ("B", 5.0, 1)
        );
        // The nearest frame would have named B's neighbour A at (0,0) or
        // (2,0), distance 2, and B's (0,3) at 5: same order here; k cuts.
        let one = people_by_mean(rows.iter().map(|(l, v)| (*l, v.as_slice())), &[1.0, 1.0], 1);
        assert_eq!(one.len(), 1);
    }

    /// Where the nearest frame and the nearest mean disagree: A's frames
    /// straddle the query, B has one frame closer than either of A's.
    #[test]
    fn the_mean_can_name_another_person_than_the_nearest_frame() {
        let rows: Vec<(&str, Vec<f32>)> = vec![
            ("A", vec![-1.0]),
            ("A", vec![1.0]),
            ("B", vec![0.9]),
            ("B", vec![3.0]),
        ];
        // Query 0.8: nearest frame B (0.1 away); means A 0, B 1.95.
        let p = people_by_mean(rows.iter().map(|(l, v)| (*l, v.as_slice())), &[0.8], 2);
        assert_eq!(p[0].label, "A");
        assert!((p[0].dist_sq - 0.64).abs() < 1e-6);
    }

    /// Ties go to the smaller label.
    #[test]
    fn equal_distances_rank_by_label() {
        let rows: Vec<(&str, Vec<f32>)> = vec![("b", vec![1.0]), ("a", vec![-1.0])];
        let p = people_by_mean(rows.iter().map(|(l, v)| (*l, v.as_slice())), &[0.0], 2);
        assert_eq!(p[0].label, "a");
        assert_eq!(p[1].label, "b");
    }
}
