//! Compact text tables for people and the JSON report for scripts.

use super::breakdown::{Bucket, COUNT_BINS};
use super::leave_out::LeaveOutMetrics;
use super::metrics::ratio;
use super::run::Record;
use super::score::DenseMetrics;
use serde::Serialize;
use std::fmt::Write as _;

/// The whole `--json` file.
#[derive(Clone, Debug, Serialize)]
pub struct Report<M> {
    /// `dense` (synthetic truth) or `leave_out`.
    pub kind: &'static str,
    pub source: String,
    /// What the figures depend on: thresholds, seeds, shares.
    pub settings: serde_json::Value,
    pub records: Vec<Record<M>>,
    /// `eval --worst N`: per record (`method/masks`) and group, the worst instances.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worst: Option<serde_json::Value>,
    /// `eval --confidence-sweep`: per learned-path record, each level's figures.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confidence_sweep: Option<serde_json::Value>,
}

pub fn num(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.digits$}"))
}

pub fn pct(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{:.1}", v * 100.0))
}

/// A table with a header row, columns right-aligned except the first.
pub fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let n = header.len();
    let mut width: Vec<usize> = header.iter().map(|h| h.len()).collect();
    for r in rows {
        for (w, c) in width.iter_mut().zip(r) {
            *w = (*w).max(c.len());
        }
    }
    let mut out = String::new();
    let line = |cells: &mut dyn Iterator<Item = &str>, out: &mut String| {
        for (k, (c, w)) in cells.zip(&width).enumerate() {
            let sep = if k + 1 < n { "  " } else { "" };
            if k == 0 {
                let _ = write!(out, "{c:<w$}{sep}");
            } else {
                let _ = write!(out, "{c:>w$}{sep}");
            }
        }
        out.push('\n');
    };
    line(&mut header.iter().copied(), &mut out);
    for r in rows {
        line(&mut r.iter().map(String::as_str), &mut out);
    }
    out
}

const DENSE_HEADER: [&str; 15] = [
    "group",
    "inst",
    "fallbk",
    "abstain",
    "frustum",
    "mIoU",
    "prec",
    "recall",
    "virtual",
    "MAE m",
    "RMSE m",
    "band MAE",
    "leak %",
    "no-truth %",
    "in-box %",
];

fn dense_row(name: &str, m: &DenseMetrics) -> Vec<String> {
    let (s, d) = (&m.segmentation, &m.depth);
    vec![
        name.to_string(),
        m.instances.to_string(),
        m.fallbacks.to_string(),
        m.abstained_instances.to_string(),
        s.frustum_points.to_string(),
        num(s.miou, 3),
        num(s.precision, 3),
        num(s.recall, 3),
        d.virtual_points.to_string(),
        num(d.with_truth.mae_m, 3),
        num(d.with_truth.rmse_m, 3),
        num(d.boundary.mae_m, 3),
        pct(d.with_truth.leak_rate),
        pct(d.no_truth_share),
        pct(d.in_box_share),
    ]
}

/// One table per record (overall and every group), then a one-line-per-record summary.
pub fn dense_tables(records: &[Record<DenseMetrics>]) -> String {
    let mut out = String::new();
    for r in records {
        let _ = writeln!(
            out,
            "== {} on {} masks: {} frames, {} ms/frame ({})",
            r.method,
            r.masks,
            r.frames,
            num(r.mean_frame_ms, 1),
            r.served_by
        );
        let rows: Vec<Vec<String>> = r.groups.rows().into_iter().map(|(n, m)| dense_row(&n, m)).collect();
        out += &table(&DENSE_HEADER, &rows);
        out += &split_table(r);
        out.push('\n');
    }
    if records.len() > 1 {
        out += "== summary (all instances)\n";
        let mut header = DENSE_HEADER;
        header[0] = "method/masks";
        let rows: Vec<Vec<String>> =
            records.iter().map(|r| dense_row(&format!("{}/{}", r.method, r.masks), &r.groups.overall)).collect();
        out += &table(&header, &rows);
    }
    out
}

/// The error split of one record: per group, each bucket's instances and
/// its part of the MAE (`+m`, the parts add up to the MAE), then why the
/// fallbacks happened.
fn split_table(r: &Record<DenseMetrics>) -> String {
    let mut header = vec!["error split".to_string(), "MAE m".to_string()];
    for b in Bucket::ALL {
        header.push(format!("{} n", b.short()));
        header.push(format!("{} +m", b.short()));
    }
    header.push("well MAE".to_string());
    let rows: Vec<Vec<String>> = r
        .groups
        .rows()
        .into_iter()
        .map(|(name, m)| {
            let mut row = vec![name, num(m.depth.with_truth.mae_m, 3)];
            for b in Bucket::ALL {
                let t = m.error_split.buckets.get(b.name());
                row.push(t.map_or_else(|| "-".to_string(), |t| t.instances.to_string()));
                row.push(num(t.and_then(|t| t.mae_contribution_m), 3));
            }
            row.push(num(m.error_split.buckets.get(Bucket::WellSegmented.name()).and_then(|t| t.mae_m), 3));
            row
        })
        .collect();
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    let mut out = String::from("\n");
    out += &table(&header, &rows);
    let s = &r.groups.overall.error_split;
    let hist = |h: &std::collections::BTreeMap<String, u64>| {
        COUNT_BINS.iter().map(|k| h.get(*k).copied().unwrap_or(0).to_string()).collect::<Vec<_>>().join("/")
    };
    let _ = writeln!(
        out,
        "fallbacks: {} ({} with an empty frustum); by points kept {}: {}; by frustum points on the object: {}",
        r.groups.overall.fallbacks,
        s.fallback_empty_frustum,
        COUNT_BINS.join("/"),
        hist(&s.fallback_kept_points),
        hist(&s.fallback_foreground_points)
    );
    let _ = writeln!(
        out,
        "abstained: {}; by points kept {}: {}; by frustum points on the object: {}",
        r.groups.overall.abstained_instances,
        COUNT_BINS.join("/"),
        hist(&s.abstained_kept_points),
        hist(&s.abstained_foreground_points)
    );
    let c = &r.groups.overall.claims;
    let _ = writeln!(
        out,
        "claims: {} instances left {} kept points to a larger instance whose surface they lie on; {} of them were then abstained on, {} served",
        c.instances,
        c.points,
        c.abstained,
        c.instances.saturating_sub(c.abstained)
    );
    let d = &r.groups.overall.depth;
    let before = d.virtual_points + d.edge_trimmed_points;
    let _ = writeln!(
        out,
        "edge trim: {} virtual points left out at mask edges, {} % of the {before} before the trim (not scored)",
        d.edge_trimmed_points,
        pct(ratio(d.edge_trimmed_points, before)),
    );
    out
}

const LEAVE_OUT_HEADER: [&str; 9] =
    ["group", "inst", "in box+mask", "hidden", "covered", "coverage %", "MAE m", "RMSE m", "leak %"];

fn leave_out_row(name: &str, m: &LeaveOutMetrics) -> Vec<String> {
    vec![
        name.to_string(),
        m.instances.to_string(),
        m.candidate_points.to_string(),
        m.hidden_points.to_string(),
        m.covered_points.to_string(),
        pct(m.coverage),
        num(m.mae_m, 3),
        num(m.rmse_m, 3),
        pct(m.leak_rate),
    ]
}

pub fn leave_out_tables(records: &[Record<LeaveOutMetrics>]) -> String {
    let mut out = String::new();
    for r in records {
        let _ = writeln!(
            out,
            "== leave-out, {} on {} masks: {} frames, {} ms/frame ({})",
            r.method,
            r.masks,
            r.frames,
            num(r.mean_frame_ms, 1),
            r.served_by
        );
        let rows: Vec<Vec<String>> = r.groups.rows().into_iter().map(|(n, m)| leave_out_row(&n, m)).collect();
        out += &table(&LEAVE_OUT_HEADER, &rows);
        out.push('\n');
    }
    if records.len() > 1 {
        out += "== summary (all instances)\n";
        let mut header = LEAVE_OUT_HEADER;
        header[0] = "method/masks";
        let rows: Vec<Vec<String>> =
            records.iter().map(|r| leave_out_row(&format!("{}/{}", r.method, r.masks), &r.groups.overall)).collect();
        out += &table(&header, &rows);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_align_and_show_missing_values() {
        let t =
            table(&["group", "MAE"], &[vec!["all".into(), num(Some(0.12345), 3)], vec!["Car".into(), num(None, 3)]]);
        assert_eq!(t, "group    MAE\nall    0.123\nCar        -\n");
        assert_eq!(pct(Some(0.1234)), "12.3");
    }
}
