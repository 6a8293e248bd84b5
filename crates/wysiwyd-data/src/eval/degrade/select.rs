//! The selection rules and the pooled MAE of a frame set under a budget.
//!
//! Every rule fills the frame's budget the same way: instances in the
//! rule's order, each taken when its cost still fits, else skipped (a
//! smaller one later may fit). The service's own rule is replayed through
//! `admission::choose`, so what is measured is the code that serves.

use super::{CurveInstance, Errors, GainTable};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Duration;
use wysiwyd_core::infer::admission::{self, Candidate};

/// Which instances keep the learned path.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rule {
    /// The service's rule: `admission::expected_gain_of` (depth and
    /// off-median share) per cost, through `admission::choose`.
    Admission,
    /// The same with the depth-only `admission::expected_gain`.
    DepthTable,
    /// The same greedy ratio with a gain table by depth and vertices fitted on another split.
    Fitted,
    /// The same with a table by depth and the frustum's off-median share.
    FittedOff,
    /// Greedy by the true gain per cost (known only in hindsight: the bound).
    Oracle,
    NearestFirst,
    FarFirst,
    CheapestFirst,
    /// A seeded shuffle; the curve averages several draws.
    Random,
}

impl Rule {
    pub const ALL: [Rule; 9] = [
        Rule::Admission,
        Rule::DepthTable,
        Rule::Fitted,
        Rule::FittedOff,
        Rule::Oracle,
        Rule::NearestFirst,
        Rule::FarFirst,
        Rule::CheapestFirst,
        Rule::Random,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Rule::Admission => "admission",
            Rule::DepthTable => "depth-table",
            Rule::Fitted => "fitted",
            Rule::FittedOff => "fitted-off",
            Rule::Oracle => "oracle",
            Rule::NearestFirst => "nearest-first",
            Rule::FarFirst => "far-first",
            Rule::CheapestFirst => "cheapest-first",
            Rule::Random => "random",
        }
    }
}

/// Takes instances in `order` while their cost fits what is left of `budget_ms`.
pub fn fill(order: &[usize], costs: &[f64], budget_ms: f64) -> Vec<bool> {
    let mut keep = vec![false; costs.len()];
    let mut left = budget_ms;
    for &i in order {
        let (Some(&c), Some(k)) = (costs.get(i), keep.get_mut(i)) else { continue };
        if c <= left && !*k {
            left -= c;
            *k = true;
        }
    }
    keep
}

fn sorted_by(n: usize, key: impl Fn(usize) -> f64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| key(a).total_cmp(&key(b)));
    order
}

fn duration_ms(ms: f64) -> Duration {
    Duration::from_secs_f64(ms.max(0.0) / 1000.0)
}

/// Greedy by `gain` per cost through the service's `admission::choose`.
fn by_ratio(frame: &[CurveInstance], budget_ms: f64, gain: impl Fn(&CurveInstance) -> f32) -> Vec<bool> {
    let candidates: Vec<Candidate> =
        frame.iter().map(|c| Candidate { gain: gain(c), cost: duration_ms(c.cost_ms) }).collect();
    admission::choose(&candidates, duration_ms(budget_ms))
}

/// The fitted tables, when there are.
#[derive(Clone, Copy, Debug, Default)]
pub struct Fitted<'a> {
    pub by_vertices: Option<&'a GainTable>,
    pub by_off_share: Option<&'a GainTable>,
}

impl<'a> Fitted<'a> {
    fn table(self, rule: Rule) -> Option<&'a GainTable> {
        match rule {
            Rule::Fitted => self.by_vertices,
            Rule::FittedOff => self.by_off_share,
            _ => None,
        }
    }
}

/// Which instances of `frame` keep the learned path under `rule`.
/// `fitted` are the tables for [`Rule::Fitted`] and [`Rule::FittedOff`]
/// (none: nothing kept).
pub fn select(
    rule: Rule,
    frame: &[CurveInstance],
    budget_ms: f64,
    fitted: Fitted<'_>,
    rng: &mut ChaCha8Rng,
) -> Vec<bool> {
    let costs: Vec<f64> = frame.iter().map(|c| c.cost_ms).collect();
    let n = frame.len();
    let at = |i: usize| frame.get(i);
    match rule {
        Rule::Admission => {
            by_ratio(frame, budget_ms, |c| admission::expected_gain_of(c.depth_m, c.off_share, c.mdc_vertices))
        }
        Rule::DepthTable => by_ratio(frame, budget_ms, |c| admission::expected_gain(c.depth_m, c.mdc_vertices)),
        Rule::Fitted | Rule::FittedOff => match fitted.table(rule) {
            Some(t) => by_ratio(frame, budget_ms, |c| t.gain(c)),
            None => vec![false; n],
        },
        Rule::Oracle => {
            // Only instances the learned path actually improves.
            let ratio = |i: usize| at(i).map_or(0.0, |c| -c.gain() / c.cost_ms.max(1e-9));
            let order: Vec<usize> =
                sorted_by(n, ratio).into_iter().filter(|&i| at(i).is_some_and(|c| c.gain() > 0.0)).collect();
            fill(&order, &costs, budget_ms)
        }
        Rule::NearestFirst => fill(&sorted_by(n, |i| at(i).map_or(0.0, |c| f64::from(c.depth_m))), &costs, budget_ms),
        Rule::FarFirst => fill(&sorted_by(n, |i| at(i).map_or(0.0, |c| -f64::from(c.depth_m))), &costs, budget_ms),
        Rule::CheapestFirst => fill(&sorted_by(n, |i| costs.get(i).copied().unwrap_or(0.0)), &costs, budget_ms),
        Rule::Random => {
            let mut order: Vec<usize> = (0..n).collect();
            order.shuffle(rng);
            fill(&order, &costs, budget_ms)
        }
    }
}

/// The pooled errors of `frame` when `keep` picks the learned path.
pub fn pooled(frame: &[CurveInstance], keep: &[bool]) -> Errors {
    let mut e = Errors::default();
    for (c, k) in frame.iter().zip(keep) {
        e.add(if *k { c.learned } else { c.nearest });
    }
    e
}

/// One point of the curve: a rule at a per-frame budget, over all frames.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CurvePoint {
    pub rule: &'static str,
    pub budget_ms: f64,
    /// Pooled over every vertex with truth of every frame (for `random`, the mean over draws).
    pub mae_m: Option<f64>,
    /// Mean over frames of each frame's own pooled MAE.
    pub mean_frame_mae_m: Option<f64>,
    /// Share of the instances that kept the learned path.
    pub learned_share: f64,
    /// Model time the kept instances use, mean per frame.
    pub used_ms: f64,
}

/// Draws averaged for [`Rule::Random`].
pub const RANDOM_DRAWS: u64 = 16;

/// The curve: every rule at every budget (the same budget for each frame).
pub fn curve(
    frames: &[Vec<CurveInstance>],
    budgets_ms: &[f64],
    rules: &[Rule],
    fitted: Fitted<'_>,
    seed: u64,
) -> Vec<CurvePoint> {
    let instances: usize = frames.iter().map(Vec::len).sum();
    let mut out = Vec::new();
    for &rule in rules {
        if matches!(rule, Rule::Fitted | Rule::FittedOff) && fitted.table(rule).is_none() {
            continue;
        }
        let draws = if rule == Rule::Random { RANDOM_DRAWS } else { 1 };
        for &budget in budgets_ms {
            let (mut mae, mut frame_mae, mut kept, mut used) = (Vec::new(), Vec::new(), 0usize, 0.0);
            for draw in 0..draws {
                let mut rng = ChaCha8Rng::seed_from_u64(seed ^ draw.wrapping_mul(0x9E37_79B9_7F4A_7C15));
                let mut total = Errors::default();
                for frame in frames {
                    let keep = select(rule, frame, budget, fitted, &mut rng);
                    let e = pooled(frame, &keep);
                    total.add(e);
                    frame_mae.extend(e.mae());
                    kept += keep.iter().filter(|k| **k).count();
                    used += frame.iter().zip(&keep).filter(|(_, k)| **k).map(|(c, _)| c.cost_ms).sum::<f64>();
                }
                mae.extend(total.mae());
            }
            let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
            let runs = (draws as usize * frames.len()).max(1);
            out.push(CurvePoint {
                rule: rule.name(),
                budget_ms: budget,
                mae_m: mean(&mae),
                mean_frame_mae_m: mean(&frame_mae),
                learned_share: kept as f64 / (instances.max(1) * draws as usize) as f64,
                used_ms: used / runs as f64,
            });
        }
    }
    out
}

/// Budgets from 0 up to the costliest frame's full learned cost, every
/// `step_ms` (the last one covers every frame).
pub fn default_budgets(frames: &[Vec<CurveInstance>], step_ms: f64) -> Vec<f64> {
    let full = frames.iter().map(|f| f.iter().map(|c| c.cost_ms).sum::<f64>()).fold(0.0, f64::max);
    let step = step_ms.max(0.1);
    let n = (full / step).ceil() as usize;
    (0..=n).map(|k| k as f64 * step).collect()
}

/// The CSV form of the curve, one row per point.
pub fn csv(points: &[CurvePoint]) -> String {
    let num = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.5}"));
    let mut s = String::from("rule,budget_ms,mae_m,mean_frame_mae_m,learned_share,used_ms\n");
    for p in points {
        s.push_str(&format!(
            "{},{},{},{},{:.4},{:.3}\n",
            p.rule,
            p.budget_ms,
            num(p.mae_m),
            num(p.mean_frame_mae_m),
            p.learned_share,
            p.used_ms
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inst(depth_m: f32, cost_ms: f64, learned: (f64, u64), nearest: (f64, u64)) -> CurveInstance {
        CurveInstance {
            frame: "f".into(),
            instance: 0,
            class: "Car".into(),
            depth_m,
            ifst_points: 100,
            mdc_vertices: 100,
            off_share: 0.0,
            cost_ms,
            learned: Errors { sum_abs: learned.0, count: learned.1 },
            nearest: Errors { sum_abs: nearest.0, count: nearest.1 },
        }
    }

    fn rng() -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(1)
    }

    #[test]
    fn fill_skips_what_does_not_fit_and_takes_smaller_ones_later() {
        let costs = [3.0, 5.0, 1.0, 2.0];
        assert_eq!(fill(&[1, 0, 2, 3], &costs, 6.0), [false, true, true, false]);
        assert_eq!(fill(&[0, 1, 2, 3], &costs, 6.0), [true, false, true, true]);
        assert_eq!(fill(&[0, 1, 2, 3], &costs, 0.0), [false; 4]);
        assert_eq!(fill(&[0, 1, 2, 3], &costs, 11.0), [true; 4]);
        // Out-of-range and repeated indices are harmless.
        assert_eq!(fill(&[9, 2, 2], &costs, 10.0), [false, false, true, false]);
    }

    #[test]
    fn rules_order_by_depth_cost_and_gain() {
        // Gains (nearest - learned): 1, 8, 3; costs 2, 4, 1 ms.
        let f = [
            inst(10.0, 2.0, (1.0, 10), (2.0, 10)),
            inst(50.0, 4.0, (2.0, 10), (10.0, 10)),
            inst(30.0, 1.0, (1.0, 10), (4.0, 10)),
        ];
        let s = |r| select(r, &f, 4.0, Fitted::default(), &mut rng());
        assert_eq!(s(Rule::NearestFirst), [true, false, true]);
        assert_eq!(s(Rule::FarFirst), [false, true, false]);
        assert_eq!(s(Rule::CheapestFirst), [true, false, true]);
        // Ratios 0.5, 2, 3: the third, then the second does not fit (1 + 4 > 4), the first does.
        assert_eq!(s(Rule::Oracle), [true, false, true]);
        assert_eq!(select(Rule::Oracle, &f, 5.0, Fitted::default(), &mut rng()), [false, true, true]);
        // No fitted table: nothing is kept by that rule.
        assert_eq!(s(Rule::Fitted), [false; 3]);
        // The random rule keeps within the budget.
        let k = s(Rule::Random);
        assert!(f.iter().zip(&k).filter(|(_, k)| **k).map(|(c, _)| c.cost_ms).sum::<f64>() <= 4.0);
    }

    #[test]
    fn oracle_leaves_instances_the_model_makes_worse() {
        let f = [inst(10.0, 1.0, (5.0, 10), (2.0, 10)), inst(10.0, 1.0, (1.0, 10), (2.0, 10))];
        assert_eq!(select(Rule::Oracle, &f, 100.0, Fitted::default(), &mut rng()), [false, true]);
    }

    #[test]
    fn the_curve_pools_vertices_over_frames() {
        let frames = vec![
            vec![inst(10.0, 2.0, (1.0, 10), (3.0, 10)), inst(50.0, 2.0, (2.0, 20), (12.0, 20))],
            vec![inst(30.0, 2.0, (0.0, 0), (0.0, 0)), inst(30.0, 1.0, (4.0, 10), (6.0, 10))],
        ];
        let pts = curve(&frames, &[0.0, 2.0, 100.0], &[Rule::NearestFirst], Fitted::default(), 0);
        let mae: Vec<f64> = pts.iter().map(|p| p.mae_m.unwrap()).collect();
        // Budget 0: all nearest, (3 + 12 + 6) / 40. Budget 2: frame 1 keeps the
        // near one (1 + 12), frame 2 the first (empty), then the 1 ms one does not fit: 6.
        // Everything: (1 + 2 + 4) / 40.
        assert!((mae[0] - 21.0 / 40.0).abs() < 1e-12, "{mae:?}");
        assert!((mae[1] - 19.0 / 40.0).abs() < 1e-12, "{mae:?}");
        assert!((mae[2] - 7.0 / 40.0).abs() < 1e-12, "{mae:?}");
        // The per-frame mean: frame 1 (13 / 30), frame 2 (6 / 10).
        assert!((pts[1].mean_frame_mae_m.unwrap() - (13.0 / 30.0 + 0.6) / 2.0).abs() < 1e-12);
        assert_eq!((pts[1].learned_share, pts[1].used_ms), (0.5, 2.0));
        assert_eq!(pts[2].learned_share, 1.0);
        assert_eq!(default_budgets(&frames, 2.0), [0.0, 2.0, 4.0]);
        let text = csv(&pts);
        assert!(text.starts_with("rule,budget_ms,mae_m") && text.lines().count() == 4, "{text}");
        // The fitted rule is left out without a table.
        assert!(curve(&frames, &[1.0], &[Rule::Fitted, Rule::FittedOff], Fitted::default(), 0).is_empty());
    }
}
