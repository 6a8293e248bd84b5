//! `wysiwyd eval --worst N`: the instances with the largest depth MAE, per
//! group, with what the breakdown says about each, so the worst cases can
//! be looked at (`wysiwyd densify --plot` on their frame).

use super::breakdown::Bucket;
use super::groups::distance_bin;
use super::report::{num, table};
use super::score::DenseTally;
use serde::Serialize;
use wysiwyd_core::frame::InstanceResult;
use wysiwyd_core::geometry::kitti::Label;

/// Instances with fewer virtual points with truth are not ranked: a mean of
/// two or three points says little about an instance.
pub const WORST_MIN_POINTS: u64 = 10;

/// One scored instance.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct InstanceScore {
    pub frame: String,
    pub instance: u64,
    pub class: String,
    /// The label's camera depth (z of the 3D box's bottom centre).
    pub depth_m: f64,
    pub distance: &'static str,
    pub occlusion: i32,
    pub bucket: Bucket,
    /// Virtual points with truth.
    pub points: u64,
    pub mae_m: Option<f64>,
    pub precision: Option<f64>,
    pub recall: Option<f64>,
    pub frustum_points: u64,
    pub kept_points: u64,
    pub foreground_points: u64,
    /// Kept points that hit another labelled object, not the background.
    pub kept_on_other_object: u64,
    /// The service's confidence score and its parts (None where IFST did not run).
    pub confidence: Option<f32>,
    pub kept_probability: Option<f32>,
    pub abstained: bool,
}

impl InstanceScore {
    pub fn new(frame: &str, instance: u64, label: &Label, t: &DenseTally) -> InstanceScore {
        let bucket = Bucket::ALL.into_iter().find(|b| t.breakdown.bucket(*b).instances > 0);
        let c = &t.confusion;
        InstanceScore {
            frame: frame.to_string(),
            instance,
            class: label.kind.clone(),
            depth_m: label.location[2],
            distance: distance_bin(label),
            occlusion: label.occluded,
            bucket: bucket.unwrap_or(Bucket::WellSegmented),
            points: t.depth.count,
            mae_m: t.depth.mae(),
            precision: c.precision(),
            recall: c.recall(),
            frustum_points: c.total(),
            kept_points: t.kept,
            foreground_points: c.tp + c.fn_,
            kept_on_other_object: t.kept_on_other,
            confidence: None,
            kept_probability: None,
            abstained: false,
        }
    }

    /// With the confidence the service gave the instance.
    pub fn with_confidence(self, result: &InstanceResult) -> InstanceScore {
        InstanceScore {
            confidence: result.confidence.map(|c| c.score),
            kept_probability: result.confidence.map(|c| c.kept_probability),
            abstained: result.abstained,
            ..self
        }
    }

    /// Whether the instance is in the table row named `group` (`all`, a
    /// class, a distance bin, `occl 2`).
    pub fn in_group(&self, group: &str) -> bool {
        group == "all"
            || group == self.class
            || group == self.distance
            || group.strip_prefix("occl ").is_some_and(|o| o == self.occlusion.to_string())
    }
}

/// The `n` instances of `group` with the largest MAE (at least
/// [`WORST_MIN_POINTS`] points), worst first.
pub fn worst<'a>(scores: &'a [InstanceScore], group: &str, n: usize) -> Vec<&'a InstanceScore> {
    let mut v: Vec<&InstanceScore> =
        scores.iter().filter(|s| s.in_group(group) && s.points >= WORST_MIN_POINTS && s.mae_m.is_some()).collect();
    v.sort_by(|a, b| b.mae_m.partial_cmp(&a.mae_m).unwrap_or(std::cmp::Ordering::Equal));
    v.truncate(n);
    v
}

const HEADER: [&str; 13] = [
    "frame",
    "inst",
    "class",
    "z m",
    "occl",
    "bucket",
    "points",
    "MAE m",
    "prec",
    "recall",
    "kept/frustum",
    "fg",
    "conf",
];

pub fn worst_table(rows: &[&InstanceScore]) -> String {
    let rows: Vec<Vec<String>> = rows
        .iter()
        .map(|s| {
            vec![
                s.frame.clone(),
                s.instance.to_string(),
                s.class.clone(),
                format!("{:.1}", s.depth_m),
                s.occlusion.to_string(),
                s.bucket.name().to_string(),
                s.points.to_string(),
                num(s.mae_m, 3),
                num(s.precision, 3),
                num(s.recall, 3),
                format!("{}/{}", s.kept_points, s.frustum_points),
                s.foreground_points.to_string(),
                num(s.confidence.map(f64::from), 2),
            ]
        })
        .collect();
    table(&HEADER, &rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn score(frame: &str, class: &str, z: f64, occl: i32, points: u64, mae: f64) -> InstanceScore {
        InstanceScore {
            frame: frame.into(),
            instance: 1,
            class: class.into(),
            depth_m: z,
            distance: distance_bin(&Label::upright(class, [0.0, 0.0, z], [1.0; 3], 0.0)),
            occlusion: occl,
            bucket: Bucket::WellSegmented,
            points,
            mae_m: Some(mae),
            precision: Some(1.0),
            recall: Some(1.0),
            frustum_points: 10,
            kept_points: 10,
            foreground_points: 10,
            kept_on_other_object: 0,
            confidence: Some(0.9),
            kept_probability: Some(0.95),
            abstained: false,
        }
    }

    #[test]
    fn ranks_by_mae_within_a_group() {
        let s = [
            score("a", "Car", 50.0, 0, 40, 1.0),
            score("b", "Car", 10.0, 2, 40, 3.0),
            score("c", "Pedestrian", 45.0, 1, 40, 2.0),
            // Too few points to rank, however bad.
            score("d", "Car", 60.0, 2, 3, 9.0),
        ];
        let names = |v: Vec<&InstanceScore>| v.iter().map(|x| x.frame.clone()).collect::<Vec<_>>();
        assert_eq!(names(worst(&s, "all", 10)), ["b", "c", "a"]);
        assert_eq!(names(worst(&s, "40m+", 10)), ["c", "a"]);
        assert_eq!(names(worst(&s, "occl 2", 10)), ["b"]);
        assert_eq!(names(worst(&s, "Car", 1)), ["b"]);
        assert!(worst(&s, "Truck", 3).is_empty());
        let t = worst_table(&worst(&s, "all", 1));
        assert!(t.contains("well_segmented") && t.contains("3.000"), "{t}");
    }
}
