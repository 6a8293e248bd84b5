//! An RGB pixel buffer with the few raw drawing operations the frame
//! pictures need (points, masks, image blits), done before plotters draws
//! lines and text over the same buffer.

/// `w` x `h` RGB, row-major.
pub struct Canvas {
    pub w: u32,
    pub h: u32,
    pub rgb: Vec<u8>,
}

impl Canvas {
    pub fn new(w: u32, h: u32, fill: [u8; 3]) -> Canvas {
        let rgb = fill.iter().copied().cycle().take(w as usize * h as usize * 3).collect();
        Canvas { w, h, rgb }
    }

    fn offset(&self, x: i64, y: i64) -> Option<usize> {
        let inside = x >= 0 && y >= 0 && x < i64::from(self.w) && y < i64::from(self.h);
        inside.then(|| (y as usize * self.w as usize + x as usize) * 3)
    }

    pub fn get(&self, x: i64, y: i64) -> Option<[u8; 3]> {
        let o = self.offset(x, y)?;
        Some([*self.rgb.get(o)?, *self.rgb.get(o + 1)?, *self.rgb.get(o + 2)?])
    }

    /// Sets one pixel; outside the canvas, nothing.
    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if let Some(px) = self.offset(x, y).and_then(|o| self.rgb.get_mut(o..o + 3)) {
            px.copy_from_slice(&c);
        }
    }

    /// Fills the square of side `2 * half + 1` centred on `(x, y)`.
    pub fn square(&mut self, x: i64, y: i64, half: i64, c: [u8; 3]) {
        for dy in -half..=half {
            for dx in -half..=half {
                self.put(x + dx, y + dy, c);
            }
        }
    }

    /// Fills `[x0, x1) x [y0, y1)`.
    pub fn rect(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3]) {
        for y in y0..y1 {
            for x in x0..x1 {
                self.put(x, y, c);
            }
        }
    }
}

impl Canvas {
    /// A line from `a` to `b`, `width` pixels wide (squares stepped along it),
    /// only where `keep` says so (a panel's clip).
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), width: i64, c: [u8; 3], keep: impl Fn(i64, i64) -> bool) {
        let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as i64;
        for k in 0..=steps {
            let t = k as f64 / steps as f64;
            let (x, y) = ((a.0 + (b.0 - a.0) * t).floor() as i64, (a.1 + (b.1 - a.1) * t).floor() as i64);
            for dy in 0..width {
                for dx in 0..width {
                    if keep(x + dx, y + dy) {
                        self.put(x + dx, y + dy, c);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_inside_and_clips_outside() {
        let mut c = Canvas::new(4, 3, [1, 2, 3]);
        assert_eq!(c.rgb.len(), 36);
        assert_eq!(c.get(3, 2), Some([1, 2, 3]));
        c.put(3, 2, [9, 9, 9]);
        assert_eq!(c.get(3, 2), Some([9, 9, 9]));
        c.put(4, 0, [7, 7, 7]);
        c.put(-1, 0, [7, 7, 7]);
        assert_eq!(c.get(4, 0), None);
        assert!(!c.rgb.chunks(3).any(|p| p == [7, 7, 7]));
        c.square(0, 0, 1, [5, 5, 5]);
        assert_eq!(c.rgb.chunks(3).filter(|p| *p == [5, 5, 5]).count(), 4);
        c.rect((1, 1), (3, 3), [6, 6, 6]);
        assert_eq!(c.get(2, 2), Some([6, 6, 6]));
        assert_eq!(c.get(1, 0), Some([5, 5, 5]));
        // A diagonal line touches every row once, and the clip holds.
        let mut c = Canvas::new(5, 5, [0, 0, 0]);
        c.line((0.5, 0.5), (4.5, 4.5), 1, [1, 1, 1], |x, _| x < 4);
        let lit: Vec<bool> = (0..5).map(|i| c.get(i, i) == Some([1, 1, 1])).collect();
        assert_eq!(lit, [true, true, true, true, false]);
        assert_eq!(c.rgb.chunks(3).filter(|p| *p == [1, 1, 1]).count(), 4);
    }
}
