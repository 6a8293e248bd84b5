//! gtgen's depth against exact truth (synthetic frames): per mask pixel
//! that truly shows the object, the error of gtgen's depth, and how many
//! such pixels got one; by class, distance and occlusion (the eval groups).

use super::generate::FrameTruth;
use crate::eval::dataset::DenseTruth;
use crate::eval::groups::{Grouped, Tally};
use crate::eval::metrics::{ratio, ErrorStats};
use serde::Serialize;

/// Width of the absolute-error histogram bins the median is read from (metres).
pub const HIST_BIN_M: f64 = 0.01;
const HIST_BINS: usize = 2000;

#[derive(Clone, Debug, Default)]
pub struct GtTally {
    pub instances: u64,
    /// Objects that got no truth at all (no points, flat hull, no hit).
    pub without_truth: u64,
    pub mask_pixels: u64,
    /// Mask pixels whose exact truth is this object.
    pub on_object: u64,
    /// ... and that gtgen gave a depth.
    pub covered: u64,
    pub errors: ErrorStats,
    /// Sum of signed errors (gtgen minus truth): the bias.
    pub sum_signed: f64,
    /// |error| histogram, [`HIST_BIN_M`] bins, the last one open-ended.
    pub hist: Vec<u64>,
    /// Mask pixels that show something else (noisy masks) and got a depth anyway.
    pub off_object_given: u64,
}

impl Tally for GtTally {
    fn merge(&mut self, o: &Self) {
        self.instances += o.instances;
        self.without_truth += o.without_truth;
        self.mask_pixels += o.mask_pixels;
        self.on_object += o.on_object;
        self.covered += o.covered;
        self.errors.merge(&o.errors);
        self.sum_signed += o.sum_signed;
        if self.hist.len() < o.hist.len() {
            self.hist.resize(o.hist.len(), 0);
        }
        for (a, b) in self.hist.iter_mut().zip(&o.hist) {
            *a += b;
        }
        self.off_object_given += o.off_object_given;
    }
}

impl GtTally {
    fn add_error(&mut self, e: f64) {
        self.errors.add(e);
        self.sum_signed += e;
        if self.hist.is_empty() {
            self.hist = vec![0; HIST_BINS];
        }
        let b = ((e.abs() / HIST_BIN_M) as usize).min(HIST_BINS - 1);
        if let Some(h) = self.hist.get_mut(b) {
            *h += 1;
        }
    }

    /// Median |error|, the centre of the histogram bin holding it (0.5 cm resolution).
    pub fn median_abs(&self) -> Option<f64> {
        let n = self.errors.count;
        let mut seen = 0;
        for (i, c) in self.hist.iter().enumerate() {
            seen += c;
            if n > 0 && 2 * seen >= n {
                return Some((i as f64 + 0.5) * HIST_BIN_M);
            }
        }
        None
    }

    pub fn metrics(&self) -> GtMetrics {
        GtMetrics {
            instances: self.instances,
            without_truth: self.without_truth,
            mask_pixels: self.mask_pixels,
            on_object_pixels: self.on_object,
            coverage: ratio(self.covered, self.on_object),
            mae_m: self.errors.mae(),
            bias_m: (self.errors.count > 0).then(|| self.sum_signed / self.errors.count as f64),
            rmse_m: self.errors.rmse(),
            median_abs_m: self.median_abs(),
            over_1m: self.errors.leak_rate(),
            off_object_given: ratio(self.off_object_given, self.mask_pixels - self.on_object.min(self.mask_pixels)),
        }
    }
}

/// The report form of a [`GtTally`].
#[derive(Clone, Debug, Serialize)]
pub struct GtMetrics {
    pub instances: u64,
    pub without_truth: u64,
    pub mask_pixels: u64,
    pub on_object_pixels: u64,
    /// Share of on-object pixels given a depth.
    pub coverage: Option<f64>,
    pub mae_m: Option<f64>,
    /// Mean signed error (negative: nearer than the truth, as the alpha expansion makes it).
    pub bias_m: Option<f64>,
    pub rmse_m: Option<f64>,
    pub median_abs_m: Option<f64>,
    /// Share of scored pixels with |error| > 1 m.
    pub over_1m: Option<f64>,
    /// Share of the mask's off-object pixels given a depth (noisy masks).
    pub off_object_given: Option<f64>,
}

/// Adds every object of `t` to `into`, scored against `truth` (same frame; ids = label line + 1).
pub fn score_frame(t: &FrameTruth, truth: &DenseTruth, into: &mut Grouped<GtTally>) {
    let w = t.width();
    for o in &t.objects {
        let Some(label) = t.frame.labels.get(o.instance.label_index) else { continue };
        let id = o.instance.label_index as u64 + 1;
        let mut tally = GtTally { instances: 1, ..GtTally::default() };
        if o.pixels.is_empty() {
            tally.without_truth = 1;
        }
        let mut given = std::collections::HashMap::with_capacity(o.pixels.len());
        for &(x, y, z) in &o.pixels {
            given.insert((x, y), z);
        }
        for (x, y) in o.instance.mask.pixels() {
            tally.mask_pixels += 1;
            let ours = given.get(&(x, y)).copied();
            match truth.depth_for(w, x, y, id) {
                Ok(d) => {
                    tally.on_object += 1;
                    if let Some(z) = ours {
                        tally.covered += 1;
                        tally.add_error(f64::from(z) - f64::from(d));
                    }
                }
                Err(_) => tally.off_object_given += u64::from(ours.is_some()),
            }
        }
        into.add(label, &tally);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_from_the_histogram() {
        let mut t = GtTally::default();
        for e in [0.004, -0.031, 0.052, 2.5, -0.012] {
            t.add_error(e);
        }
        // |e| sorted: 0.004 0.012 0.031 0.052 2.5 -> the median 0.031 lies in bin 3 (0.03..0.04).
        assert!((t.median_abs().unwrap() - 0.035).abs() < 1e-12);
        assert_eq!(t.errors.leaks, 1);
        let mut all = GtTally::default();
        all.merge(&t);
        all.merge(&t);
        assert!((all.median_abs().unwrap() - 0.035).abs() < 1e-12);
        assert_eq!(GtTally::default().median_abs(), None);
    }
}
