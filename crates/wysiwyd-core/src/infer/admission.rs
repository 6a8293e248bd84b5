//! Admission by predicted completion, and which instances keep the learned
//! path when not all of them can: pure decisions over the predictions the
//! batchers make ([`super::Batcher::predict`]), so they are tested without
//! clocks or models.
//!
//! A frame is refused before any compute when its predicted completion is
//! past its deadline, unless it may be degraded: then the instances the time
//! left cannot carry through both models are served by `nearest`, chosen by
//! expected MAE gain ([`expected_gain_of`]) per second of model time
//! ([`choose`]). `wysiwyd eval --degrade-curve` measures the rules.

use crate::error::Error;
use std::time::Duration;

/// What a frame gets.
#[derive(Clone, Debug, PartialEq)]
pub enum Decision {
    /// Every instance on the learned path.
    Learned,
    /// Some instances by `nearest`: pick them once their sizes are known.
    Degrade,
    /// RESOURCE_EXHAUSTED (`DEADLINE_UNREACHABLE`) with a retry hint.
    Refuse(Error),
}

impl Decision {
    /// `learned`, `degrade` or `refuse` (the admission events' `decision`).
    pub fn name(&self) -> &'static str {
        match self {
            Decision::Learned => "learned",
            Decision::Degrade => "degrade",
            Decision::Refuse(_) => "refuse",
        }
    }
}

/// The predictions one frame is admitted on.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Forecast {
    /// Time left before the deadline; `None` = no deadline.
    pub remaining: Option<Duration>,
    /// Predicted duration with every instance on the learned path (CPU
    /// stages + both models' backlogs and the frame's own model work);
    /// `None` = no batch measured yet. Calibrated (see `estimate::Calibration`).
    pub learned: Option<Duration>,
    /// The same before calibration (what the calibration learns from).
    pub raw_learned: Option<Duration>,
    /// Predicted duration with every instance degraded (CPU stages only).
    pub cheap: Duration,
    /// Time for the work already queued and computing to drain (the retry hint).
    pub backlog: Duration,
    /// Nothing waits or computes in either batcher.
    pub idle: bool,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

/// Learned, degraded or refused. An idle service always tries the learned
/// path: only running batches refresh the rate, so a stale, pessimistic
/// estimate must not refuse every frame forever.
pub fn decide(f: &Forecast, may_degrade: bool) -> Decision {
    let (Some(remaining), Some(learned)) = (f.remaining, f.learned) else { return Decision::Learned };
    if learned <= remaining || f.idle {
        return Decision::Learned;
    }
    if may_degrade && f.cheap <= remaining {
        return Decision::Degrade;
    }
    let err = Error::exhausted(format!(
        "the frame would be answered in about {:.0} ms, past its deadline in {:.0} ms: the service is busy{}; \
         retry later, with a longer deadline, or allow degradation (options.allow_degrade)",
        ms(learned),
        ms(remaining),
        if may_degrade { " (even without the models it would not finish in time)" } else { "" },
    ))
    .with_reason("DEADLINE_UNREACHABLE")
    .with_retry_after(f.backlog.max(Duration::from_millis(1)));
    Decision::Refuse(err)
}

/// Expected depth-MAE gain of the learned path over `nearest`, metres per
/// virtual point, by the instance's depth: `(up to this depth m, gain)`.
/// From `wysiwyd eval --method all` on the synthetic test split (seed 3,
/// noisy masks; README "Quality"): nearest minus wysiwyd MAE per distance
/// bin, 0.358 - 0.047, 1.019 - 0.274, 1.815 - 1.014. Superseded by
/// [`expected_gain_of`], which measured better (README "Under load").
pub const GAIN_BY_DEPTH: [(f32, f32); 3] = [(20.0, 0.311), (40.0, 0.745), (f32::INFINITY, 0.801)];

/// Expected total absolute-error reduction of serving an instance at
/// `depth_m` with `points` virtual points by the learned path, by depth
/// alone ([`GAIN_BY_DEPTH`]).
pub fn expected_gain(depth_m: f32, points: usize) -> f32 {
    let per_point = GAIN_BY_DEPTH.iter().find(|(upto, _)| depth_m < *upto).map_or(0.0, |(_, g)| *g);
    per_point * points as f32
}

/// Upper edges of [`GAIN_PER_VERTEX`]'s depth rows, metres (median frustum depth).
pub const GAIN_DEPTH_EDGES: [f32; 6] = [10.0, 20.0, 30.0, 40.0, 50.0, f32::INFINITY];
/// Upper edges of its columns: the frustum's off-median share (`pipeline::work::InstanceSize::off_share`).
pub const GAIN_OFF_EDGES: [f32; 4] = [0.05, 0.15, 0.35, f32::INFINITY];

/// The learned path's saving over `nearest`, metres per MDCNet vertex, by
/// median frustum depth (rows) and off-median share (columns). Fitted by
/// `wysiwyd eval --degrade-curve --degrade-fit` (table `fitted-off`) on the
/// synthetic *val* split, seed 1, 40 frames, 747 instances, noisy masks;
/// the two cells with fewer than 8 instances (0-10 m and 10-20 m, share
/// over 0.35) take their left neighbour's value, so the gain never falls as
/// the clutter grows. Where the mask holds no background `nearest` is
/// nearly as good as the models (0.01-0.1 m per vertex); where a third of
/// the frustum is off the object the models save 0.5-1.3 m per vertex.
pub const GAIN_PER_VERTEX: [[f32; 4]; 6] = [
    [0.046, 0.189, 0.603, 0.603],
    [0.048, 0.280, 0.658, 0.658],
    [0.081, 0.313, 0.513, 1.266],
    [0.095, 0.184, 0.528, 1.121],
    [0.012, 0.207, 0.753, 0.840],
    [0.015, 0.313, 0.679, 0.825],
];

/// Expected total absolute-error reduction of serving the instance by the
/// learned path: [`GAIN_PER_VERTEX`] times its MDCNet vertices. On the
/// synthetic test seeds 3 and 4 it keeps the frame MAE up to a quarter
/// lower than [`expected_gain`] at the same model-time budget (at about a
/// quarter of the full learned cost), 6-11 % lower averaged over budgets
/// (README "Under load").
/// (Plain numbers, not `pipeline::work::InstanceSize`: `infer` may not
/// import `pipeline`, its sibling layer.)
pub fn expected_gain_of(depth_m: f32, off_share: f32, mdc_vertices: usize) -> f32 {
    let row = GAIN_DEPTH_EDGES.iter().position(|&e| depth_m < e).unwrap_or(GAIN_DEPTH_EDGES.len() - 1);
    let col = GAIN_OFF_EDGES.iter().position(|&e| off_share <= e).unwrap_or(GAIN_OFF_EDGES.len() - 1);
    let per_vertex = GAIN_PER_VERTEX.get(row).and_then(|r| r.get(col)).copied().unwrap_or(0.0);
    per_vertex * mdc_vertices as f32
}

/// One instance that could keep the learned path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// [`expected_gain`].
    pub gain: f32,
    /// Its model compute time (IFST + MDCNet at the measured rates).
    pub cost: Duration,
}

/// Which candidates keep the learned path within `budget` of model time:
/// greedily by gain per second (the knapsack's classic ratio rule; an
/// instance that does not fit is skipped and smaller ones still may).
pub fn choose(candidates: &[Candidate], budget: Duration) -> Vec<bool> {
    let ratio = |c: &Candidate| f64::from(c.gain) / c.cost.as_secs_f64().max(1e-9);
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by(|&a, &b| {
        let (ra, rb) = (candidates.get(a).map_or(0.0, ratio), candidates.get(b).map_or(0.0, ratio));
        rb.total_cmp(&ra)
    });
    let mut keep = vec![false; candidates.len()];
    let mut left = budget;
    for i in order {
        let (Some(c), Some(k)) = (candidates.get(i), keep.get_mut(i)) else { continue };
        if c.cost <= left {
            left -= c.cost;
            *k = true;
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::ErrorKind;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn forecast(remaining: u64, learned: u64) -> Forecast {
        Forecast {
            remaining: Some(ms(remaining)),
            learned: Some(ms(learned)),
            raw_learned: None,
            cheap: ms(10),
            backlog: ms(70),
            idle: false,
        }
    }

    #[test]
    fn in_time_is_learned_late_is_refused_with_a_retry_hint() {
        assert_eq!(decide(&forecast(100, 90), false), Decision::Learned);
        let Decision::Refuse(e) = decide(&forecast(100, 180), false) else { panic!("not refused") };
        assert_eq!((e.kind, e.reason()), (ErrorKind::ResourceExhausted, "DEADLINE_UNREACHABLE"));
        assert_eq!(e.retry_after, Some(ms(70)));
        assert!(e.message.contains("180 ms") && e.message.contains("100 ms"), "{e}");
    }

    #[test]
    fn no_deadline_no_estimate_or_an_idle_service_always_tries() {
        assert_eq!(decide(&Forecast { remaining: None, ..forecast(0, 500) }, false), Decision::Learned);
        assert_eq!(decide(&Forecast { learned: None, ..forecast(10, 0) }, false), Decision::Learned);
        assert_eq!(decide(&Forecast { idle: true, ..forecast(10, 500) }, false), Decision::Learned);
    }

    #[test]
    fn degradable_frames_degrade_while_the_cheap_path_fits() {
        assert_eq!(decide(&forecast(100, 180), true), Decision::Degrade);
        let f = Forecast { cheap: ms(120), ..forecast(100, 180) };
        assert!(matches!(decide(&f, true), Decision::Refuse(_)));
    }

    #[test]
    fn far_instances_gain_more_per_point() {
        assert!(expected_gain(45.0, 100) > expected_gain(25.0, 100));
        assert!(expected_gain(25.0, 100) > 2.0 * expected_gain(10.0, 100));
        assert_eq!(expected_gain(10.0, 0), 0.0);
    }

    #[test]
    fn cluttered_frustums_gain_more_than_clean_ones() {
        let size = |depth_m, off_share, mdc_vertices| (depth_m, off_share, mdc_vertices);
        let expected_gain_of = |(d, o, v): (f32, f32, usize)| expected_gain_of(d, o, v);
        for depth in [5.0, 15.0, 25.0, 35.0, 45.0, 80.0] {
            let g: Vec<f32> = [0.0, 0.1, 0.3, 0.6].iter().map(|&o| expected_gain_of(size(depth, o, 100))).collect();
            assert!(g.windows(2).all(|w| w[0] <= w[1]), "{depth} m: {g:?}");
            assert!(g[3] > 5.0 * g[0], "{depth} m: {g:?}");
        }
        assert!((expected_gain_of(size(25.0, 0.5, 200)) - 1.266 * 200.0).abs() < 1e-3);
        // Row and column edges: 10 m is the second row, a share of 0.05 the first column.
        assert_eq!(expected_gain_of(size(10.0, 0.05, 1)), GAIN_PER_VERTEX[1][0]);
        assert_eq!(expected_gain_of(size(10.0, 0.0, 0)), 0.0);
    }

    #[test]
    fn choose_takes_the_best_ratio_first_and_fills_the_budget() {
        let c = |gain, cost_ms| Candidate { gain, cost: ms(cost_ms) };
        // Ratios: 1/ms, 2/ms, 0.5/ms, 3/ms.
        let cands = [c(10.0, 10), c(40.0, 20), c(15.0, 30), c(15.0, 5)];
        assert_eq!(choose(&cands, ms(25)), [false, true, false, true]);
        // 5 + 20 + 10 = 35: the third best fits too.
        assert_eq!(choose(&cands, ms(35)), [true, true, false, true]);
        assert_eq!(choose(&cands, ms(0)), [false; 4]);
        assert_eq!(choose(&cands, ms(1000)), [true; 4]);
    }
}
