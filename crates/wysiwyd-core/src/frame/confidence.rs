//! How far an instance's learned answer is backed by the lidar, and when the
//! service should answer nothing rather than guess.
//!
//! The error analysis (models/README.md) found that most of the far and
//! occluded error comes from instances where IFST kept a handful of points,
//! often none of them on the object: the frustum holds almost no return from
//! it. Their virtual points then sit metres off, on the background, and a
//! detector turns them into false positives. The score below is what the
//! pipeline knows at that moment, before the mesh and MDCNet run: how many
//! points IFST kept, and how sure it was of them. An instance scored below the
//! request's `min_confidence` is answered with no virtual points, flagged
//! `abstained`, and skips the mesh and MDCNet.

/// Kept points at which the evidence term reaches 1 - 1/e: one or two kept
/// points are weak evidence, a dozen are strong.
pub const EVIDENCE_POINTS: f32 = 3.0;

/// The support of one instance's learned answer.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Confidence {
    /// In [0, 1]: `kept_probability * (1 - exp(-kept / EVIDENCE_POINTS))`.
    pub score: f32,
    /// Mean IFST foreground probability over the kept points IFST scored
    /// (0 when it kept none).
    pub kept_probability: f32,
    /// Frustum points IFST kept.
    pub kept: usize,
}

impl Confidence {
    /// From the IFST logits of the scored points it kept, and the number of
    /// frustum points kept in all (the unscored ones take a neighbour's label).
    pub fn of(kept_logits: impl IntoIterator<Item = f32>, kept: usize) -> Confidence {
        let (mut sum, mut n) = (0.0f64, 0u32);
        for x in kept_logits {
            sum += f64::from(sigmoid(x));
            n += 1;
        }
        let kept_probability = if n == 0 { 0.0 } else { (sum / f64::from(n)) as f32 };
        let evidence = 1.0 - (-(kept as f32) / EVIDENCE_POINTS).exp();
        Confidence { score: (kept_probability * evidence).clamp(0.0, 1.0), kept_probability, kept }
    }

    /// The `fallback_reason` of an abstained instance.
    pub fn abstain_reason(&self, min: f32) -> String {
        let points = if self.kept == 1 { "point" } else { "points" };
        format!(
            "abstained: confidence {:.2} is below min_confidence {min:.2} (IFST kept {} {points}, mean foreground \
             probability {:.2}): too little lidar evidence on the object to place it",
            self.score, self.kept, self.kept_probability
        )
    }
}

/// IFST's foreground probability from its logit.
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn more_and_surer_points_score_higher() {
        let none = Confidence::of([], 0);
        assert_eq!((none.score, none.kept_probability), (0.0, 0.0));
        let one = Confidence::of([4.0], 1);
        let few = Confidence::of([4.0; 3], 3);
        let many = Confidence::of([4.0; 30], 30);
        assert!(one.score < few.score && few.score < many.score, "{one:?} {few:?} {many:?}");
        // Three sure points: p = sigmoid(4) = 0.982, evidence 1 - 1/e.
        assert!((few.score - 0.982 * (1.0 - (-1.0f32).exp())).abs() < 1e-3, "{few:?}");
        let unsure = Confidence::of([0.2; 30], 30);
        assert!(unsure.score < 0.56 && unsure.score > 0.5, "{unsure:?}");
        assert!(many.score <= 1.0);
    }

    #[test]
    fn the_reason_names_the_evidence() {
        let c = Confidence::of([1.0, 2.0], 2);
        let r = c.abstain_reason(0.4);
        assert!(r.contains("kept 2 points") && r.contains("below min_confidence 0.40"), "{r}");
        assert!(Confidence::of([1.0], 1).abstain_reason(0.5).contains("kept 1 point,"));
    }
}
