//! Measurement windows, as perf_analyzer runs them: after a warm-up, the
//! samples of fixed windows (a duration, or a number of answers) are
//! collected until the last three windows agree (each window's throughput
//! and p50 latency within `stability_pct` of the three's mean), or
//! `max_windows` have passed; the level is then reported from those last
//! three windows.

use crate::conn::{Outcome, Sample};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;
use wysiwyd::client::percentile;

/// Windows that must agree.
pub const STABLE_WINDOWS: usize = 3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WindowSize {
    Time(Duration),
    Requests(usize),
}

#[derive(Clone, Copy, Debug)]
pub struct Plan {
    pub warmup: Duration,
    pub window: WindowSize,
    pub stability_pct: f64,
    pub max_windows: usize,
}

/// One window's summary, what stability is judged on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowStats {
    pub seconds: f64,
    pub answered: usize,
    /// Served frames per second.
    pub throughput: f64,
    /// p50 latency of the served frames, ms (NaN when none was served).
    pub p50_ms: f64,
}

impl WindowStats {
    pub fn of(samples: &[Sample], seconds: f64) -> WindowStats {
        let mut ms: Vec<f64> = samples
            .iter()
            .filter(|s| matches!(s.outcome, Outcome::Ok { .. }))
            .map(|s| s.latency.as_secs_f64() * 1000.0)
            .collect();
        ms.sort_unstable_by(f64::total_cmp);
        WindowStats {
            seconds,
            answered: samples.len(),
            throughput: ms.len() as f64 / seconds.max(1e-9),
            p50_ms: percentile(&ms, 0.5).unwrap_or(f64::NAN),
        }
    }
}

/// Whether every value is within `pct` percent of their mean. All-zero
/// agrees; NaN (no latency measured) agrees only with NaN.
fn agree(values: &[f64], pct: f64) -> bool {
    if values.iter().all(|v| v.is_nan()) {
        return true;
    }
    if values.iter().any(|v| v.is_nan()) {
        return false;
    }
    let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
    values.iter().all(|v| (v - mean).abs() <= mean.abs() * pct / 100.0)
}

/// Whether the last [`STABLE_WINDOWS`] windows agree in throughput and p50.
pub fn is_stable(windows: &[WindowStats], pct: f64) -> bool {
    let Some(last) = windows.len().checked_sub(STABLE_WINDOWS).and_then(|s| windows.get(s..)) else {
        return false;
    };
    let tput: Vec<f64> = last.iter().map(|w| w.throughput).collect();
    let p50: Vec<f64> = last.iter().map(|w| w.p50_ms).collect();
    agree(&tput, pct) && agree(&p50, pct)
}

/// What a level measured: the samples and length of its last windows.
#[derive(Debug, Default)]
pub struct Measured {
    pub samples: Vec<Sample>,
    pub seconds: f64,
    pub windows: Vec<WindowStats>,
    pub stable: bool,
}

/// Reads samples from the workers until the plan is done (see the module
/// docs). Returns early, with what it has, when every worker has gone.
pub async fn measure(rx: &mut mpsc::UnboundedReceiver<Sample>, plan: &Plan) -> Measured {
    let warm_until = Instant::now() + plan.warmup;
    let mut closed = false;
    while !closed {
        tokio::select! {
            s = rx.recv() => closed = s.is_none(),
            _ = tokio::time::sleep_until(warm_until) => break,
        }
    }
    let mut kept: Vec<(Vec<Sample>, f64)> = Vec::new();
    let mut windows = Vec::new();
    let mut stable = false;
    while !closed && windows.len() < plan.max_windows.max(1) {
        let start = Instant::now();
        let mut batch = Vec::new();
        match plan.window {
            WindowSize::Time(d) => {
                let end = start + d;
                loop {
                    tokio::select! {
                        s = rx.recv() => match s {
                            Some(s) => batch.push(s),
                            None => { closed = true; break; }
                        },
                        _ = tokio::time::sleep_until(end) => break,
                    }
                }
            }
            WindowSize::Requests(n) => {
                while batch.len() < n.max(1) {
                    match rx.recv().await {
                        Some(s) => batch.push(s),
                        None => {
                            closed = true;
                            break;
                        }
                    }
                }
            }
        }
        let seconds = start.elapsed().as_secs_f64();
        windows.push(WindowStats::of(&batch, seconds));
        kept.push((batch, seconds));
        if kept.len() > STABLE_WINDOWS {
            kept.remove(0);
        }
        if is_stable(&windows, plan.stability_pct) {
            stable = true;
            break;
        }
    }
    let seconds = kept.iter().map(|(_, s)| s).sum();
    let samples = kept.into_iter().flat_map(|(b, _)| b).collect();
    Measured { samples, seconds, windows, stable }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn w(throughput: f64, p50_ms: f64) -> WindowStats {
        WindowStats { seconds: 1.0, answered: 0, throughput, p50_ms }
    }

    #[test]
    fn three_windows_within_the_percentage_are_stable() {
        assert!(is_stable(&[w(100.0, 10.0), w(104.0, 10.4), w(97.0, 9.8)], 5.0));
        // 100, 110, 90: mean 100, 10 % off at the edges.
        assert!(is_stable(&[w(100.0, 10.0), w(110.0, 10.0), w(90.0, 10.0)], 10.0));
        assert!(!is_stable(&[w(100.0, 10.0), w(110.0, 10.0), w(90.0, 10.0)], 9.0));
        // Throughput agrees, latency does not.
        assert!(!is_stable(&[w(100.0, 10.0), w(100.0, 14.0), w(100.0, 10.0)], 10.0));
        // Only the last three count.
        assert!(is_stable(&[w(10.0, 90.0), w(100.0, 10.0), w(101.0, 10.0), w(99.0, 10.0)], 5.0));
        // Fewer than three never are.
        assert!(!is_stable(&[w(100.0, 10.0), w(100.0, 10.0)], 50.0));
        // Nothing served in any: stable (an overloaded level must still end).
        assert!(is_stable(&[w(0.0, f64::NAN), w(0.0, f64::NAN), w(0.0, f64::NAN)], 10.0));
        assert!(!is_stable(&[w(0.0, f64::NAN), w(5.0, 3.0), w(0.0, f64::NAN)], 10.0));
    }

    #[test]
    fn window_stats_count_only_served_frames_in_latency() {
        let t = Instant::now();
        let s = |ms: u64, ok: bool| Sample {
            done: t,
            latency: Duration::from_millis(ms),
            outcome: if ok {
                Outcome::Ok { instances: 1, timings: Default::default(), degraded: 0, virtual_points: 0 }
            } else {
                Outcome::Err("RESOURCE_EXHAUSTED".into())
            },
        };
        let st = WindowStats::of(&[s(10, true), s(30, true), s(20, true), s(1, false)], 2.0);
        assert_eq!((st.answered, st.throughput, st.p50_ms), (4, 1.5, 20.0));
    }

    /// A fake worker: an answer every `gap`, taking `latency(whole seconds since it started)`.
    fn spawn_producer(
        gap: Duration,
        latency: impl Fn(usize) -> Duration + Send + 'static,
    ) -> mpsc::UnboundedReceiver<Sample> {
        let (tx, rx) = mpsc::unbounded_channel();
        tokio::spawn(async move {
            let start = Instant::now();
            for k in 0.. {
                tokio::time::sleep(gap).await;
                let sample = Sample {
                    done: Instant::now(),
                    latency: latency((start.elapsed().as_secs_f64()) as usize),
                    outcome: Outcome::Ok { instances: 2, timings: Default::default(), degraded: 0, virtual_points: 0 },
                };
                if tx.send(sample).is_err() || k > 1_000_000 {
                    break;
                }
            }
        });
        rx
    }

    #[tokio::test(start_paused = true)]
    async fn a_steady_load_stops_after_three_windows() {
        let mut rx = spawn_producer(Duration::from_millis(10), |_| Duration::from_millis(5));
        let plan = Plan {
            warmup: Duration::from_millis(500),
            window: WindowSize::Time(Duration::from_secs(1)),
            stability_pct: 5.0,
            max_windows: 10,
        };
        let m = measure(&mut rx, &plan).await;
        assert!(m.stable);
        assert_eq!(m.windows.len(), 3);
        assert!((m.seconds - 3.0).abs() < 0.05, "{}", m.seconds);
        // 100 answers a second, 3 windows.
        assert!((m.samples.len() as i64 - 300).abs() <= 3, "{}", m.samples.len());
        assert!(m.windows.iter().all(|w| (w.throughput - 100.0).abs() < 3.0), "{:?}", m.windows);
    }

    #[tokio::test(start_paused = true)]
    async fn a_drifting_load_runs_to_max_windows_and_is_marked_unstable() {
        // Latency doubles every second: no three windows agree within 5 %.
        let mut rx = spawn_producer(Duration::from_millis(10), |s| Duration::from_millis(10 * (3u64 << s) / 2));
        let plan = Plan {
            warmup: Duration::ZERO,
            window: WindowSize::Time(Duration::from_secs(1)),
            stability_pct: 5.0,
            max_windows: 5,
        };
        let m = measure(&mut rx, &plan).await;
        assert!(!m.stable);
        assert_eq!(m.windows.len(), 5);
        // Reported from the last three windows only.
        assert!((m.seconds - 3.0).abs() < 0.05, "{}", m.seconds);
    }

    #[tokio::test(start_paused = true)]
    async fn request_windows_hold_that_many_answers() {
        let mut rx = spawn_producer(Duration::from_millis(10), |_| Duration::from_millis(5));
        let plan =
            Plan { warmup: Duration::ZERO, window: WindowSize::Requests(7), stability_pct: 50.0, max_windows: 4 };
        let m = measure(&mut rx, &plan).await;
        assert!(m.stable);
        assert_eq!(m.windows.iter().map(|w| w.answered).collect::<Vec<_>>(), [7, 7, 7]);
        assert_eq!(m.samples.len(), 21);
    }
}
