//! Human-readable output shared by `densify` and `send`: per-instance lines
//! and median stage timings over repeated runs.

use wysiwyd_core::frame::{InstanceResult, Stage, StageTimings};

/// Median of each stage over `runs` (microseconds), in stage order.
pub fn median_stages(runs: &[StageTimings]) -> Vec<(&'static str, u64)> {
    if runs.is_empty() {
        return Vec::new();
    }
    Stage::ALL
        .iter()
        .map(|&stage| {
            let mut v: Vec<u64> = runs.iter().map(|t| t.get(stage)).collect();
            v.sort_unstable();
            (stage.name(), v.get(v.len() / 2).copied().unwrap_or(0))
        })
        .collect()
}

pub fn print_timings(runs: &[StageTimings]) {
    let label = if runs.len() > 1 { format!("median of {} runs", runs.len()) } else { "one run".to_string() };
    println!("stage timings ({label}):");
    for (name, us) in median_stages(runs) {
        println!("  {name:<15} {:>9.3} ms", us as f64 / 1000.0);
    }
}

pub fn print_instances(instances: &[InstanceResult]) {
    println!(
        "{:>4}  {:<12} {:>8} {:>6} {:>8} {:>5}  {:<8} note",
        "id", "class", "frustum", "kept", "virtual", "conf", "method"
    );
    for i in instances {
        println!(
            "{:>4}  {:<12} {:>8} {:>6} {:>8} {:>5}  {:<8} {}",
            i.id,
            i.class_name,
            i.frustum_count,
            i.kept_count,
            i.virtual_points.len(),
            confidence_cell(i.confidence.map(|c| c.score)),
            i.method.name(),
            i.fallback_reason.as_deref().unwrap_or("")
        );
    }
}

/// A confidence score as the instance tables print it (`-` where IFST did not run).
pub fn confidence_cell(c: Option<f32>) -> String {
    c.map_or_else(|| "-".to_string(), |c| format!("{c:.2}"))
}
