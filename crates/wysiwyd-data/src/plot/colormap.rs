//! Depth colours: the turbo colormap over a fixed depth range, so the same
//! colour means the same distance in every picture and both panels.

/// Depths mapped onto the colormap (metres, camera z); beyond it the end colours.
pub const DEPTH_RANGE_M: (f64, f64) = (0.0, 70.0);

/// Turbo (Mikhailov, Google 2019) at 17 evenly spaced stops, taken from
/// its published polynomial fit; between stops, linear blends.
const TURBO: [[u8; 3]; 17] = [
    [35, 23, 27],
    [73, 62, 175],
    [68, 106, 238],
    [50, 149, 247],
    [38, 189, 225],
    [41, 221, 187],
    [64, 243, 146],
    [102, 253, 109],
    [150, 250, 80],
    [198, 235, 59],
    [238, 208, 45],
    [255, 171, 36],
    [255, 128, 29],
    [238, 84, 21],
    [201, 45, 12],
    [161, 18, 2],
    [144, 13, 0],
];

/// The colormap at `t` in 0..=1 (clamped; NaN maps to the low end).
pub fn turbo(t: f64) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (TURBO.len() - 1) as f64;
    let i = (x.floor() as usize).min(TURBO.len() - 2);
    let f = x - i as f64;
    let (a, b) = (TURBO[i], TURBO[i + 1]);
    std::array::from_fn(|c| (f64::from(a[c]) + (f64::from(b[c]) - f64::from(a[c])) * f).round() as u8)
}

/// The colour of camera depth `z` metres.
pub fn depth_color(z: f64) -> [u8; 3] {
    let (lo, hi) = DEPTH_RANGE_M;
    turbo((z - lo) / (hi - lo))
}

/// `fg` laid over `bg` with opacity `alpha` (0..=1).
pub fn blend(fg: [u8; 3], bg: [u8; 3], alpha: f64) -> [u8; 3] {
    std::array::from_fn(|c| (f64::from(fg[c]) * alpha + f64::from(bg[c]) * (1.0 - alpha)).round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ends_and_clamping() {
        assert_eq!(depth_color(0.0), TURBO[0]);
        assert_eq!(depth_color(-5.0), TURBO[0]);
        assert_eq!(depth_color(f64::NAN), TURBO[0]);
        assert_eq!(depth_color(70.0), TURBO[16]);
        assert_eq!(depth_color(500.0), TURBO[16]);
        // A stop is hit exactly, and halfway between two stops is their mean.
        assert_eq!(turbo(0.5), TURBO[8]);
        let mid = turbo(0.5 / 16.0 * 2.0 + 0.5 / 16.0);
        assert_eq!(mid, [71, 84, 207]);
        // Near is blue-ish, far red-ish: the map is not flat.
        let (near, far) = (depth_color(5.0), depth_color(60.0));
        assert!(near[2] > near[0] && far[0] > far[2], "{near:?} {far:?}");
    }

    #[test]
    fn blending() {
        assert_eq!(blend([200, 100, 0], [0, 0, 0], 0.5), [100, 50, 0]);
        assert_eq!(blend([1, 2, 3], [9, 9, 9], 1.0), [1, 2, 3]);
        assert_eq!(blend([1, 2, 3], [9, 9, 9], 0.0), [9, 9, 9]);
    }
}
