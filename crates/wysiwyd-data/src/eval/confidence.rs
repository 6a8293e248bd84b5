//! `wysiwyd eval --confidence-sweep`: what each `min_confidence` would give.
//!
//! The learned path runs once with abstaining off (every instance served);
//! each instance's tally and confidence are kept. For a level `c`, the
//! instances scored below `c` are counted as the service would answer them,
//! abstained (no virtual points, their segmentation still scored), and the
//! rest as served. So one pass gives the whole trade-off: the error and
//! leaks that abstaining removes against the share of the object surface
//! (truth vertices) that goes unserved.

use super::groups::Grouped;
use super::metrics::ratio;
use super::report::{num, pct, table};
use super::score::DenseTally;
use serde::Serialize;
use wysiwyd_core::geometry::kitti::Label;

/// The levels the sweep reports unless told others.
pub const DEFAULT_LEVELS: [f32; 10] = [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6];

/// The groups whose MAE the table shows beside the overall figures.
pub const SHOWN_GROUPS: [&str; 4] = ["40m+", "occl 2", "Pedestrian", "Cyclist"];

/// Every learned-path instance of a run: its label, confidence and tally.
#[derive(Clone, Debug, Default)]
pub struct Sweep {
    instances: Vec<(Label, Option<f32>, DenseTally)>,
}

/// One level of the sweep.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Level {
    pub min_confidence: f32,
    pub instances: u64,
    pub abstained: u64,
    /// Virtual points with truth served, over those served with abstaining off.
    pub truth_points_served: Option<f64>,
    pub mae_m: Option<f64>,
    pub rmse_m: Option<f64>,
    pub leak_rate: Option<f64>,
    pub in_box_share: Option<f64>,
    pub fallbacks: u64,
    /// MAE of [`SHOWN_GROUPS`], in that order.
    pub group_mae_m: Vec<(String, Option<f64>)>,
    /// Each baseline's MAE on exactly the instances served at this level
    /// (`Sweep::with_confidences_of`), so the ratio compares like with like.
    pub baseline_mae_m: Vec<(String, Option<f64>)>,
}

impl DenseTally {
    /// This instance as the service answers it when it abstains: no virtual
    /// points; what IFST kept is still scored.
    pub fn abstained(&self) -> DenseTally {
        DenseTally {
            instances: self.instances,
            empty: self.instances,
            abstained: self.instances,
            confusion: self.confusion,
            kept: self.kept,
            ..DenseTally::default()
        }
    }
}

impl Sweep {
    pub fn add(&mut self, label: &Label, confidence: Option<f32>, tally: &DenseTally) {
        self.instances.push((label.clone(), confidence, tally.clone()));
    }

    /// The run's tallies had every instance below `min` abstained. Instances
    /// without a confidence (IFST did not run on them) are never abstained.
    pub fn grouped_at(&self, min: f32) -> Grouped<DenseTally> {
        let mut g = Grouped::default();
        for (label, confidence, t) in &self.instances {
            let abstain = confidence.is_some_and(|c| c < min) && t.abstained == 0;
            g.add(label, &if abstain { t.abstained() } else { t.clone() });
        }
        g
    }

    /// This run's instances with `learned`'s confidences: a baseline run on
    /// the same frames and masks (so the same instances in the same order)
    /// scored on the instances the learned path serves at each level. None
    /// when the two runs do not hold the same instances.
    pub fn with_confidences_of(&self, learned: &Sweep) -> Option<Sweep> {
        let same = self.instances.len() == learned.instances.len()
            && self.instances.iter().zip(&learned.instances).all(|(a, b)| a.0 == b.0);
        same.then(|| Sweep {
            instances: self
                .instances
                .iter()
                .zip(&learned.instances)
                .map(|((label, _, t), (_, c, _))| (label.clone(), *c, t.clone()))
                .collect(),
        })
    }

    /// The figures at each level; `baselines` (name, sweep carrying this
    /// run's confidences) add their MAE on the same served instances.
    pub fn levels(&self, levels: &[f32], baselines: &[(String, Sweep)]) -> Vec<Level> {
        let served_all = self.grouped_at(0.0).overall.depth.count;
        levels
            .iter()
            .map(|&min| {
                let g = self.grouped_at(min);
                let rows = g.rows();
                let o = &g.overall;
                Level {
                    min_confidence: min,
                    instances: o.instances,
                    abstained: o.abstained,
                    truth_points_served: ratio(o.depth.count, served_all),
                    mae_m: o.depth.mae(),
                    rmse_m: o.depth.rmse(),
                    leak_rate: o.depth.leak_rate(),
                    in_box_share: ratio(o.in_box, o.virtual_points),
                    fallbacks: o.fallbacks,
                    group_mae_m: SHOWN_GROUPS
                        .iter()
                        .map(|name| {
                            let mae = rows.iter().find(|(n, _)| n == name).and_then(|(_, t)| t.depth.mae());
                            (name.to_string(), mae)
                        })
                        .collect(),
                    baseline_mae_m: baselines
                        .iter()
                        .map(|(name, b)| (name.clone(), b.grouped_at(min).overall.depth.mae()))
                        .collect(),
                }
            })
            .collect()
    }
}

pub fn levels_table(levels: &[Level]) -> String {
    let mut header: Vec<String> =
        ["min conf", "abstained", "truth pts served %", "MAE m"].iter().map(|h| h.to_string()).collect();
    if let Some(l) = levels.first() {
        header.extend(l.baseline_mae_m.iter().map(|(name, _)| format!("{name} MAE")));
    }
    header.extend(["RMSE m", "leak %", "in-box %", "fallbk"].iter().map(|h| h.to_string()));
    header.extend(SHOWN_GROUPS.iter().map(|g| format!("{g} MAE")));
    let rows: Vec<Vec<String>> = levels
        .iter()
        .map(|l| {
            let mut r = vec![
                format!("{:.2}", l.min_confidence),
                format!("{} of {}", l.abstained, l.instances),
                pct(l.truth_points_served),
                num(l.mae_m, 3),
            ];
            r.extend(l.baseline_mae_m.iter().map(|(_, m)| num(*m, 3)));
            r.extend([num(l.rmse_m, 3), pct(l.leak_rate), pct(l.in_box_share), l.fallbacks.to_string()]);
            r.extend(l.group_mae_m.iter().map(|(_, m)| num(*m, 3)));
            r
        })
        .collect();
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    table(&header, &rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::metrics::ErrorStats;

    fn tally(errors: &[f64], in_box: u64) -> DenseTally {
        let mut depth = ErrorStats::default();
        for e in errors {
            depth.add(*e);
        }
        DenseTally {
            instances: 1,
            virtual_points: errors.len() as u64,
            in_box,
            depth,
            kept: 5,
            ..DenseTally::default()
        }
    }

    #[test]
    fn abstaining_removes_the_low_confidence_errors() {
        let near = Label::upright("Car", [0.0, 1.5, 10.0], [1.5, 1.6, 4.0], 0.0);
        let far = Label { occluded: 2, ..Label::upright("Pedestrian", [0.0, 1.5, 50.0], [1.7, 0.6, 0.8], 0.0) };
        let mut s = Sweep::default();
        s.add(&near, Some(0.9), &tally(&[0.1, -0.1, 0.1, 0.1], 4));
        s.add(&far, Some(0.1), &tally(&[30.0, 20.0], 0));
        // No confidence (IFST did not run): never abstained.
        s.add(&near, None, &tally(&[0.2, 0.2], 2));
        // A baseline on the same instances: its far instance is as bad, its near ones worse.
        let mut b = Sweep::default();
        b.add(&near, None, &tally(&[1.0; 4], 0));
        b.add(&far, None, &tally(&[30.0, 20.0], 0));
        b.add(&near, None, &tally(&[1.0; 2], 0));
        let b = b.with_confidences_of(&s).unwrap();
        assert!(Sweep::default().with_confidences_of(&s).is_none(), "different instances");
        let l = s.levels(&[0.0, 0.5], &[("nearest".to_string(), b)]);
        assert_eq!(l[1].baseline_mae_m, vec![("nearest".to_string(), Some(1.0))]);
        assert_eq!((l[0].abstained, l[1].abstained), (0, 1));
        assert_eq!(l[1].instances, 3);
        assert!((l[0].mae_m.unwrap() - 50.8 / 8.0).abs() < 1e-9, "{:?}", l[0]);
        assert!((l[1].mae_m.unwrap() - 0.8 / 6.0).abs() < 1e-9, "{:?}", l[1]);
        assert_eq!(l[1].truth_points_served, Some(0.75));
        assert_eq!(l[0].leak_rate, Some(0.25));
        assert_eq!(l[1].leak_rate, Some(0.0));
        assert_eq!(l[1].in_box_share, Some(1.0));
        // The far group has nothing left to score.
        assert_eq!(l[1].group_mae_m[0], ("40m+".to_string(), None));
        assert_eq!(l[0].group_mae_m[0].1, Some(25.0));
        let t = levels_table(&l);
        assert!(t.contains("1 of 3") && t.contains("75.0") && t.contains("nearest MAE"), "{t}");
        // The abstained tally keeps the segmentation, drops the points.
        let a = tally(&[1.0], 1).abstained();
        assert_eq!((a.instances, a.empty, a.abstained, a.kept, a.virtual_points, a.depth.count), (1, 1, 1, 5, 0, 0));
    }
}
