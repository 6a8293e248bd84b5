//! Size statistics of the exported items: what the models' latency depends
//! on (points per frustum, V2 per mask, T), per instance and summarised.

use super::item::InstanceSample;
use serde_json::{json, Value};
use wysiwyd_core::contract::{IFST_BUCKETS, MDC_BUCKETS};

/// One instance's sizes; 0 where the stage did not run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Sizes {
    pub frame: u32,
    pub instance: u32,
    pub class_id: u32,
    pub mask_pixels: usize,
    pub frustum: usize,
    pub frustum_fg: usize,
    /// IFST rows (`min(frustum, IFST_MAX_POINTS)`).
    pub ifst_n: usize,
    pub kept: usize,
    pub t: usize,
    pub v: [usize; 3],
    pub stride: u32,
}

impl Sizes {
    pub fn of(s: &InstanceSample) -> Sizes {
        let mut z = Sizes {
            frame: s.frame,
            instance: s.instance,
            class_id: s.class_id,
            mask_pixels: s.mask_pixels,
            ..Sizes::default()
        };
        if let Some(i) = &s.ifst {
            (z.frustum, z.frustum_fg, z.ifst_n) = (i.frustum_len, i.frustum_fg, i.item.n);
        }
        if let Some(m) = &s.mesh {
            (z.kept, z.t, z.v, z.stride) = (m.kept, m.item.t, m.item.v, m.item.stride);
        }
        z
    }
}

fn bucket(n: usize, buckets: &[usize]) -> usize {
    buckets.iter().copied().find(|&b| b >= n).unwrap_or(n)
}

fn summary(mut v: Vec<usize>) -> Value {
    if v.is_empty() {
        return json!({"count": 0});
    }
    v.sort_unstable();
    let q = |p: f64| v.get(((v.len() - 1) as f64 * p).round() as usize).copied().unwrap_or(0);
    let mean = v.iter().sum::<usize>() as f64 / v.len() as f64;
    json!({"count": v.len(), "mean": (mean * 10.0).round() / 10.0, "p50": q(0.5), "p90": q(0.9), "max": q(1.0), "sum": v.iter().sum::<usize>()})
}

/// Summaries over instances that reached each stage.
pub fn summarise(all: &[Sizes]) -> Value {
    let ifst: Vec<&Sizes> = all.iter().filter(|s| s.ifst_n > 0).collect();
    let mesh: Vec<&Sizes> = all.iter().filter(|s| s.v[2] > 0).collect();
    let col = |v: &[&Sizes], f: fn(&Sizes) -> usize| summary(v.iter().map(|s| f(s)).collect());
    json!({
        "instances": all.len(),
        "mask_pixels": summary(all.iter().map(|s| s.mask_pixels).collect()),
        "frustum_points": col(&ifst, |s| s.frustum),
        "frustum_fg_share_pct": col(&ifst, |s| s.frustum_fg * 100 / s.frustum.max(1)),
        "ifst_p": col(&ifst, |s| s.ifst_n),
        "ifst_bucket": col(&ifst, |s| bucket(s.ifst_n, &IFST_BUCKETS)),
        "kept": col(&mesh, |s| s.kept),
        "t": col(&mesh, |s| s.t),
        "v0": col(&mesh, |s| s.v[0]),
        "v1": col(&mesh, |s| s.v[1]),
        "v2": col(&mesh, |s| s.v[2]),
        "v2_bucket": col(&mesh, |s| bucket(s.v[2], &MDC_BUCKETS)),
        "stride": col(&mesh, |s| s.stride as usize),
    })
}

/// One line per instance (for `--reference`).
pub fn table(all: &[Sizes]) -> String {
    let mut out = String::from("frame inst class mask_px frustum fg ifst_P bucket kept T V0 V1 V2 bucket g\n");
    for s in all {
        out.push_str(&format!(
            "{:5} {:4} {:5} {:7} {:7} {:4} {:6} {:6} {:4} {:3} {:3} {:4} {:4} {:6} {}\n",
            s.frame,
            s.instance,
            s.class_id,
            s.mask_pixels,
            s.frustum,
            s.frustum_fg,
            s.ifst_n,
            bucket(s.ifst_n, &IFST_BUCKETS),
            s.kept,
            s.t,
            s.v[0],
            s.v[1],
            s.v[2],
            bucket(s.v[2], &MDC_BUCKETS),
            s.stride
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_quantiles() {
        let s = summary(vec![5, 1, 3, 2, 4]);
        assert_eq!(s["count"], 5);
        assert_eq!(s["p50"], 3);
        assert_eq!(s["max"], 5);
        assert_eq!(s["sum"], 15);
        assert_eq!(summary(vec![])["count"], 0);
        assert_eq!(bucket(300, &IFST_BUCKETS), 384);
        assert_eq!(bucket(4000, &IFST_BUCKETS), 4000);
    }
}
