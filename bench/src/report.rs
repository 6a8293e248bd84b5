//! Per-level results (throughput, client latency percentiles, errors by
//! status code, the server's stage medians) and their three forms: the
//! human table, CSV rows and the JSON report.

use crate::conn::Outcome;
use crate::models::{BatchTiming, ModelOnly};
use crate::window::Measured;
use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::Path;
use wysiwyd::cli::report::median_stages;
use wysiwyd::client::percentile;
use wysiwyd_server::proto_map::timings_from_proto;

/// Median per server stage, ms, in pipeline order (written as a JSON object
/// whose keys keep that order).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Stages(pub Vec<(&'static str, f64)>);

impl Stages {
    pub fn get(&self, name: &str) -> f64 {
        self.0.iter().find(|(n, _)| *n == name).map_or(0.0, |(_, v)| *v)
    }
}

impl Serialize for Stages {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

/// One load level of one endpoint.
#[derive(Clone, Debug, Serialize)]
pub struct Level {
    pub transport: &'static str,
    pub target: String,
    /// Closed loop: requests in flight.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub concurrency: Option<usize>,
    /// Open loop: offered requests per second.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rate: Option<f64>,
    /// Answers in the reported windows (served + refused).
    pub requests: usize,
    pub ok: usize,
    pub seconds: f64,
    pub throughput_fps: f64,
    pub throughput_ips: f64,
    /// Virtual points per served frame, on average: the density the
    /// frames got (`--density-budget-ms` moves it with the load).
    pub virtual_per_frame: f64,
    pub p50_ms: f64,
    pub p90_ms: f64,
    pub p95_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    /// Refusals and failures by status code, none hidden.
    pub errors: BTreeMap<String, usize>,
    /// Medians of the server-reported stage timings of the served frames.
    pub stages_p50_ms: Stages,
    pub windows: usize,
    pub stable: bool,
    /// `options.deadline_ms` of every request (absent: none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deadline_ms: Option<u32>,
    /// Served frames answered within the deadline (all served ones without one).
    pub on_time: usize,
    /// `on_time` over all answers (served + refused): the share of frames answered on time.
    pub on_time_share: f64,
    /// Served frames with at least one instance degraded under load, and those instances.
    pub degraded_frames: usize,
    pub degraded_instances: usize,
}

impl Level {
    pub fn new(
        transport: &'static str,
        target: String,
        concurrency: Option<usize>,
        rate: Option<f64>,
        m: &Measured,
        deadline_ms: u32,
    ) -> Level {
        let deadline = (deadline_ms > 0).then_some(f64::from(deadline_ms));
        let (mut on_time, mut degraded_frames, mut degraded_instances) = (0, 0, 0);
        let mut ms = Vec::new();
        let (mut instances, mut virtual_points) = (0u64, 0u64);
        let mut errors = BTreeMap::new();
        let mut timings = Vec::new();
        for s in &m.samples {
            match &s.outcome {
                Outcome::Ok { instances: n, timings: t, degraded, virtual_points: v } => {
                    virtual_points += v;
                    let latency_ms = s.latency.as_secs_f64() * 1000.0;
                    on_time += usize::from(deadline.is_none_or(|d| latency_ms <= d));
                    degraded_frames += usize::from(*degraded > 0);
                    degraded_instances += *degraded as usize;
                    ms.push(latency_ms);
                    instances += u64::from(*n);
                    timings.push(timings_from_proto(*t));
                }
                Outcome::Err(code) => *errors.entry(code.clone()).or_insert(0) += 1,
            }
        }
        ms.sort_unstable_by(f64::total_cmp);
        let p = |q: f64| percentile(&ms, q).unwrap_or(f64::NAN);
        let secs = m.seconds.max(1e-9);
        let stages = median_stages(&timings).into_iter().map(|(name, us)| (name, us as f64 / 1000.0)).collect();
        Level {
            transport,
            target,
            concurrency,
            rate,
            requests: m.samples.len(),
            ok: ms.len(),
            seconds: m.seconds,
            throughput_fps: ms.len() as f64 / secs,
            throughput_ips: instances as f64 / secs,
            virtual_per_frame: virtual_points as f64 / ms.len().max(1) as f64,
            p50_ms: p(0.5),
            p90_ms: p(0.9),
            p95_ms: p(0.95),
            p99_ms: p(0.99),
            max_ms: p(1.0),
            errors,
            stages_p50_ms: Stages(stages),
            windows: m.windows.len(),
            stable: m.stable,
            deadline_ms: (deadline_ms > 0).then_some(deadline_ms),
            on_time,
            on_time_share: on_time as f64 / m.samples.len().max(1) as f64,
            degraded_frames,
            degraded_instances,
        }
    }

    /// `c4` or `r20/s`, for tables and plot labels.
    pub fn load_label(&self) -> String {
        match (self.concurrency, self.rate) {
            (Some(c), _) => format!("c{c}"),
            (None, Some(r)) => format!("{r}/s"),
            (None, None) => "-".into(),
        }
    }

    pub fn errors_text(&self) -> String {
        if self.errors.is_empty() {
            return "0".into();
        }
        self.errors.iter().map(|(k, v)| format!("{k}:{v}")).collect::<Vec<_>>().join(";")
    }
}

/// The machine the figures were taken on.
#[derive(Clone, Debug, Serialize)]
pub struct Machine {
    pub cpu: String,
    pub cores: usize,
    /// 1-minute load average before the first and after the last level.
    pub load_avg_start: Option<f64>,
    pub load_avg_end: Option<f64>,
}

impl Machine {
    pub fn probe() -> Machine {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| s.lines().find(|l| l.starts_with("model name")).map(|l| l.to_string()))
            .and_then(|l| l.split_once(':').map(|(_, v)| v.trim().to_string()))
            .unwrap_or_else(|| std::env::consts::ARCH.to_string());
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        Machine { cpu, cores, load_avg_start: load_avg(), load_avg_end: None }
    }
}

/// The 1-minute load average (Linux), when it can be read.
pub fn load_avg() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

/// End-to-end latency of an endpoint's lightest level over the models' own time.
#[derive(Clone, Debug, Serialize)]
pub struct Overhead {
    pub transport: &'static str,
    pub level: String,
    pub end_to_end_p50_ms: f64,
    pub model_compute_p50_ms: f64,
    pub model_wall_p50_ms: f64,
    /// `end_to_end_p50_ms / model_compute_p50_ms`.
    pub ratio_over_compute: f64,
    /// `end_to_end_p50_ms / model_wall_p50_ms` (the models' stages with their batching waits).
    pub ratio_over_model_wall: f64,
    /// False when a density budget chose each frame's lattice (`--density-budget-ms`, on by
    /// default for the bench's server): the model-only pass runs every lattice at the cap, the
    /// frames at this level may have got fewer vertices, so the ratios compare unlike work.
    pub like_for_like: bool,
    /// Virtual points per frame that this level's frames got.
    pub virtual_per_frame: f64,
}

/// Everything one run measured.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub command: String,
    pub machine: Machine,
    /// What was sent: e.g. `reference (127091 points, 13 instances)`.
    pub frames: String,
    pub levels: Vec<Level>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model_only: Option<ModelOnly>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub overhead: Vec<Overhead>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub batch_sizes: Vec<BatchTiming>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub op_profile: Option<crate::profile::OpProfile>,
}

pub const TABLE_HEADER: &str = "transport      load  req   ok     fps  inst/s  virt/f   p50ms   p90ms   p95ms   p99ms   maxms  ifst q/c ms   mdc q/c ms  srv ms  stable ontime% degr.f/i errors";

pub fn table_row(l: &Level) -> String {
    let s = &l.stages_p50_ms;
    format!(
        "{:<13} {:>5} {:>4} {:>4} {:>7.2} {:>7.1} {:>7.0} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>5.1}/{:<6.1} {:>5.1}/{:<6.1} {:>6.1}  {:<6} {:>7} {:>8} {}",
        l.transport,
        l.load_label(),
        l.requests,
        l.ok,
        l.throughput_fps,
        l.throughput_ips,
        l.virtual_per_frame,
        l.p50_ms,
        l.p90_ms,
        l.p95_ms,
        l.p99_ms,
        l.max_ms,
        s.get("ifst_queue"),
        s.get("ifst_compute"),
        s.get("mdcnet_queue"),
        s.get("mdcnet_compute"),
        s.get("total"),
        if l.stable { "yes" } else { "no" },
        format!("{:>6.1}", 100.0 * l.on_time_share),
        format!("{}/{}", l.degraded_frames, l.degraded_instances),
        l.errors_text()
    )
}

/// The README's table: one Markdown row per level.
pub fn markdown(levels: &[Level]) -> String {
    let mut out = String::from(
        "| transport | load | frames/s | inst/s | p50 ms | p90 ms | p95 ms | p99 ms | max ms | IFST q / c ms | MDCNet q / c ms | server total ms | errors |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for l in levels {
        let s = &l.stages_p50_ms;
        out.push_str(&format!(
            "| {} | {} | {:.1} | {:.0} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} | {} |\n",
            l.transport,
            l.load_label(),
            l.throughput_fps,
            l.throughput_ips,
            l.p50_ms,
            l.p90_ms,
            l.p95_ms,
            l.p99_ms,
            l.max_ms,
            s.get("ifst_queue"),
            s.get("ifst_compute"),
            s.get("mdcnet_queue"),
            s.get("mdcnet_compute"),
            s.get("total"),
            l.errors_text()
        ));
    }
    out
}

/// Stage columns of the CSV, in pipeline order.
const CSV_STAGES: [&str; 12] = [
    "receive",
    "decode",
    "frustum",
    "split",
    "ifst_queue",
    "ifst_compute",
    "mesh",
    "mdcnet_queue",
    "mdcnet_compute",
    "unproject",
    "encode",
    "total",
];

pub fn csv_header() -> String {
    let mut h = vec![
        "transport",
        "target",
        "concurrency",
        "rate",
        "requests",
        "ok",
        "seconds",
        "throughput_fps",
        "throughput_ips",
        "virtual_per_frame",
        "p50_ms",
        "p90_ms",
        "p95_ms",
        "p99_ms",
        "max_ms",
        "errors",
    ]
    .into_iter()
    .map(String::from)
    .collect::<Vec<_>>();
    h.extend(CSV_STAGES.iter().map(|s| format!("{s}_p50_ms")));
    h.push("windows".into());
    h.push("stable".into());
    h.join(",")
}

pub fn csv_row(l: &Level) -> String {
    let opt = |v: Option<String>| v.unwrap_or_default();
    let mut cells = vec![
        l.transport.to_string(),
        l.target.clone(),
        opt(l.concurrency.map(|c| c.to_string())),
        opt(l.rate.map(|r| r.to_string())),
        l.requests.to_string(),
        l.ok.to_string(),
        format!("{:.3}", l.seconds),
        format!("{:.3}", l.throughput_fps),
        format!("{:.3}", l.throughput_ips),
        format!("{:.1}", l.virtual_per_frame),
        format!("{:.3}", l.p50_ms),
        format!("{:.3}", l.p90_ms),
        format!("{:.3}", l.p95_ms),
        format!("{:.3}", l.p99_ms),
        format!("{:.3}", l.max_ms),
        if l.errors.is_empty() { String::new() } else { l.errors_text() },
    ];
    cells.extend(CSV_STAGES.iter().map(|s| format!("{:.3}", l.stages_p50_ms.get(s))));
    cells.push(l.windows.to_string());
    cells.push(l.stable.to_string());
    cells.join(",")
}

pub fn write_csv(path: &Path, levels: &[Level]) -> anyhow::Result<()> {
    let mut f = std::fs::File::create(path).map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
    writeln!(f, "{}", csv_header())?;
    for l in levels {
        writeln!(f, "{}", csv_row(l))?;
    }
    Ok(())
}

pub fn write_json(path: &Path, report: &Report) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(report)?;
    std::fs::write(path, text + "\n").map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conn::Sample;
    use std::time::Duration;
    use tokio::time::Instant;
    use wysiwyd_proto::StageTimings;

    #[test]
    fn a_level_counts_served_and_refused_frames() {
        let t = Instant::now();
        let ok = |ms: u64, total_us: u64| Sample {
            done: t,
            latency: Duration::from_millis(ms),
            outcome: Outcome::Ok {
                instances: 3,
                timings: StageTimings { total_us, ..Default::default() },
                degraded: 0,
                virtual_points: ms * 10,
            },
        };
        let err = |c: &str| Sample { done: t, latency: Duration::ZERO, outcome: Outcome::Err(c.into()) };
        let m = Measured {
            samples: vec![
                ok(10, 9000),
                ok(20, 19000),
                ok(30, 29000),
                err("RESOURCE_EXHAUSTED"),
                err("RESOURCE_EXHAUSTED"),
                err("DEADLINE_EXCEEDED"),
            ],
            seconds: 2.0,
            windows: vec![],
            stable: true,
        };
        let l = Level::new("grpc-unary", "grpc://h:1".into(), Some(2), None, &m, 0);
        assert_eq!((l.requests, l.ok), (6, 3));
        assert_eq!((l.throughput_fps, l.throughput_ips), (1.5, 4.5));
        assert_eq!((l.p50_ms, l.max_ms), (20.0, 30.0));
        // Virtual points per served frame: (100 + 200 + 300) / 3.
        assert_eq!(l.virtual_per_frame, 200.0);
        assert_eq!(l.errors.get("RESOURCE_EXHAUSTED"), Some(&2));
        assert_eq!(l.errors.get("DEADLINE_EXCEEDED"), Some(&1));
        assert_eq!(l.stages_p50_ms.get("total"), 19.0);
        assert_eq!(csv_header().split(',').count(), csv_row(&l).split(',').count());
        assert!(csv_row(&l).contains("DEADLINE_EXCEEDED:1;RESOURCE_EXHAUSTED:2"));
        let json = serde_json::to_string(&l.stages_p50_ms).unwrap();
        assert!(json.starts_with(r#"{"receive":"#), "{json}");
        // Without a deadline every served frame is on time; with one, those within it.
        assert_eq!((l.on_time, l.deadline_ms), (3, None));
        let l = Level::new("grpc-unary", "grpc://h:1".into(), Some(2), None, &m, 25);
        assert_eq!((l.on_time, l.on_time_share, l.deadline_ms), (2, 2.0 / 6.0, Some(25)));
    }
}
