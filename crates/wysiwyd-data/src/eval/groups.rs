//! Splitting per-instance tallies by class, distance and occlusion.

use serde::Serialize;
use std::collections::BTreeMap;
use wysiwyd_core::geometry::kitti::Label;

/// Something that adds up over instances.
pub trait Tally: Default + Clone {
    fn merge(&mut self, other: &Self);
}

/// Distance bins by the label's camera depth (z of the box's bottom
/// centre). The names sort in bin order.
pub const DISTANCE_BINS: [&str; 3] = ["0-20m", "20-40m", "40m+"];

pub fn distance_bin(label: &Label) -> &'static str {
    let z = label.location[2];
    if z < 20.0 {
        DISTANCE_BINS[0]
    } else if z < 40.0 {
        DISTANCE_BINS[1]
    } else {
        DISTANCE_BINS[2]
    }
}

/// The same tally overall and per group.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Grouped<T> {
    pub overall: T,
    pub by_class: BTreeMap<String, T>,
    pub by_distance: BTreeMap<String, T>,
    /// KITTI occlusion level: 0 fully visible, 1 partly, 2 largely occluded (3 unknown on real labels).
    pub by_occlusion: BTreeMap<String, T>,
}

impl<T: Tally> Grouped<T> {
    pub fn add(&mut self, label: &Label, t: &T) {
        self.overall.merge(t);
        self.by_class.entry(label.kind.clone()).or_default().merge(t);
        self.by_distance.entry(distance_bin(label).to_string()).or_default().merge(t);
        self.by_occlusion.entry(label.occluded.to_string()).or_default().merge(t);
    }

    /// Adds another grouping group by group (per-frame results into a run's).
    pub fn merge(&mut self, o: &Grouped<T>) {
        self.overall.merge(&o.overall);
        for (mine, theirs) in [
            (&mut self.by_class, &o.by_class),
            (&mut self.by_distance, &o.by_distance),
            (&mut self.by_occlusion, &o.by_occlusion),
        ] {
            for (k, v) in theirs {
                mine.entry(k.clone()).or_default().merge(v);
            }
        }
    }
}

impl<T> Grouped<T> {
    /// The same groups with every tally turned into its report form.
    pub fn map<U>(&self, f: impl Fn(&T) -> U) -> Grouped<U> {
        let m = |b: &BTreeMap<String, T>| b.iter().map(|(k, v)| (k.clone(), f(v))).collect();
        Grouped {
            overall: f(&self.overall),
            by_class: m(&self.by_class),
            by_distance: m(&self.by_distance),
            by_occlusion: m(&self.by_occlusion),
        }
    }

    /// `(row name, tally)` in table order: all, classes, distances, occlusion levels.
    pub fn rows(&self) -> Vec<(String, &T)> {
        let mut rows = vec![("all".to_string(), &self.overall)];
        rows.extend(self.by_class.iter().map(|(k, v)| (k.clone(), v)));
        rows.extend(self.by_distance.iter().map(|(k, v)| (k.clone(), v)));
        rows.extend(self.by_occlusion.iter().map(|(k, v)| (format!("occl {k}"), v)));
        rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone, Default, Debug, PartialEq)]
    struct Count(u32);
    impl Tally for Count {
        fn merge(&mut self, o: &Self) {
            self.0 += o.0;
        }
    }

    fn label(kind: &str, z: f64, occ: i32) -> Label {
        Label { occluded: occ, ..Label::upright(kind, [0.0, 1.6, z], [1.5, 1.6, 4.0], 0.0) }
    }

    #[test]
    fn bins_and_groups() {
        assert_eq!(distance_bin(&label("Car", 19.99, 0)), "0-20m");
        assert_eq!(distance_bin(&label("Car", 20.0, 0)), "20-40m");
        assert_eq!(distance_bin(&label("Car", 40.0, 0)), "40m+");
        let mut g = Grouped::<Count>::default();
        g.add(&label("Car", 10.0, 0), &Count(2));
        g.add(&label("Car", 30.0, 1), &Count(3));
        g.add(&label("Pedestrian", 50.0, 1), &Count(5));
        assert_eq!(g.overall, Count(10));
        assert_eq!(g.by_class["Car"], Count(5));
        assert_eq!(g.by_distance["40m+"], Count(5));
        assert_eq!(g.by_occlusion["1"], Count(8));
        let names: Vec<String> = g.rows().into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, ["all", "Car", "Pedestrian", "0-20m", "20-40m", "40m+", "occl 0", "occl 1"]);
        assert_eq!(g.map(|c| c.0 * 2).by_class["Pedestrian"], 10);
    }
}
