//! Per-instance sampling and statistics shared by the IFST and MDCNet inputs.

/// Indices `floor(i * n / max)` for `i < max` when `n > max`, else `0..n`:
/// a fixed fractional stride that keeps exactly `max` points spread evenly
/// over the input order (the contract's "fixed-stride subsample"). An
/// integer stride `ceil(n / max)` would keep as few as `max / 2`.
pub fn stride_subsample(n: usize, max: usize) -> Vec<u32> {
    if n <= max {
        return (0..n as u32).collect();
    }
    (0..max).map(|i| ((i as u64 * n as u64) / max as u64) as u32).collect()
}

/// The median (mean of the two middle values for an even count); 0 for none.
pub fn median(values: impl IntoIterator<Item = f32>) -> f32 {
    let mut v: Vec<f32> = values.into_iter().collect();
    let n = v.len();
    if n == 0 {
        return 0.0;
    }
    let mid = n / 2;
    let (lower, upper, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    let upper = *upper;
    if n % 2 == 1 {
        return upper;
    }
    // The largest of the lower half is the other middle value.
    let below = lower.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    0.5 * (below + upper)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stride_subsample_keeps_exactly_max() {
        assert_eq!(stride_subsample(5, 8), vec![0, 1, 2, 3, 4]);
        assert_eq!(stride_subsample(10, 4), vec![0, 2, 5, 7]);
        let s = stride_subsample(5000, 2048);
        assert_eq!(s.len(), 2048);
        assert!(s.windows(2).all(|w| w[0] < w[1]) && s.last() < Some(&5000));
    }

    #[test]
    fn medians() {
        assert_eq!(median([]), 0.0);
        assert_eq!(median([3.0]), 3.0);
        assert_eq!(median([5.0, 1.0, 4.0]), 4.0);
        assert_eq!(median([5.0, 1.0, 4.0, 2.0]), 3.0);
        assert_eq!(median([7.0, 7.0, 1.0, 9.0, 7.0, 2.0]), 7.0);
    }
}
