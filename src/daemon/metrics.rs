//! Counters and a latency histogram for `GET /metrics` (Prometheus text
//! exposition format 0.0.4).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Histogram bucket upper bounds, seconds.
pub const BUCKETS: [f64; 10] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0,
];

/// Daemon counters.
#[derive(Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(String, u16), u64>>,
    query_buckets: [AtomicU64; BUCKETS.len()],
    query_count: AtomicU64,
    query_sum_us: AtomicU64,
}

impl Metrics {
    /// Counts a finished request.
    pub fn request(&self, route: &str, status: u16) {
        if let Ok(mut m) = self.requests.lock() {
            *m.entry((route.to_string(), status)).or_insert(0) += 1;
        }
    }

    /// Records one query's handling time.
    pub fn query_seconds(&self, s: f64) {
        for (b, ub) in self.query_buckets.iter().zip(BUCKETS) {
            if s <= ub {
                b.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.query_count.fetch_add(1, Ordering::Relaxed);
        self.query_sum_us
            .fetch_add((s * 1e6) as u64, Ordering::Relaxed);
    }

    /// The exposition text, with the gallery size.
    pub fn render(&self, entries: usize, uptime_s: f64) -> String {
        let mut out = String::new();
        out.push_str("# HELP scantag_requests_total HTTP requests by route and status.\n");
        out.push_str("# TYPE scantag_requests_total counter\n");
        if let Ok(m) = self.requests.lock() {
            for ((route, status), n) in m.iter() {
                out.push_str(&format!(
                    "scantag_requests_total{{route=\"{route}\",status=\"{status}\"}} {n}\n"
                ));
            }
        }
        out.push_str("# HELP scantag_query_seconds Time to answer POST /v1/query.\n");
        out.push_str("# TYPE scantag_query_seconds histogram\n");
        for (b, ub) in self.query_buckets.iter().zip(BUCKETS) {
            out.push_str(&format!(
                "scantag_query_seconds_bucket{{le=\"{ub}\"}} {}\n",
                b.load(Ordering::Relaxed)
            ));
        }
        let count = self.query_count.load(Ordering::Relaxed);
        out.push_str(&format!(
            "scantag_query_seconds_bucket{{le=\"+Inf\"}} {count}\n"
        ));
        out.push_str(&format!(
            "scantag_query_seconds_sum {}\n",
            self.query_sum_us.load(Ordering::Relaxed) as f64 / 1e6
        ));
        out.push_str(&format!("scantag_query_seconds_count {count}\n"));
        out.push_str("# HELP scantag_gallery_entries Entries in the gallery.\n");
        out.push_str("# TYPE scantag_gallery_entries gauge\n");
        out.push_str(&format!("scantag_gallery_entries {entries}\n"));
        out.push_str("# HELP scantag_uptime_seconds Seconds since start.\n");
        out.push_str("# TYPE scantag_uptime_seconds gauge\n");
        out.push_str(&format!("scantag_uptime_seconds {uptime_s:.3}\n"));
        out
    }
}
