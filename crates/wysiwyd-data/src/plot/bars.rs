//! `wysiwyd eval --plot`: depth MAE by distance bin, one bar per series
//! (method and masks) side by side in each bin.

use super::{register_font, save_png, FONT};
use crate::eval::groups::DISTANCE_BINS;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

const SIZE: (u32, u32) = (900, 560);

/// One bar per distance bin; `None` where the series has no measurement there.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub values: [Option<f64>; 3],
}

/// Draws the grouped bar chart into `path` (PNG).
pub fn plot_by_distance(path: &Path, title: &str, y_label: &str, series: &[Series]) -> anyhow::Result<()> {
    register_font()?;
    let (w, h) = SIZE;
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    draw(&mut buf, title, y_label, series).map_err(|e| anyhow::anyhow!("drawing {}: {e}", path.display()))?;
    save_png(path, w, h, buf)
}

fn draw(buf: &mut [u8], title: &str, y_label: &str, series: &[Series]) -> Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::with_buffer(buf, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let top = series.iter().flat_map(|s| s.values.iter().flatten()).fold(0.0f64, |a, b| a.max(*b));
    // Headroom for the value labels and the legend (one row per series) above the bars.
    let y_max = if top > 0.0 { top * (1.15 + 0.07 * series.len() as f64) } else { 1.0 };
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 22))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0f64..DISTANCE_BINS.len() as f64, 0.0f64..y_max)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .y_desc(y_label)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .draw()?;

    let n = series.len().max(1) as f64;
    let bar = 0.8 / n;
    for (k, s) in series.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        let bars: Vec<Rectangle<(f64, f64)>> = s
            .values
            .iter()
            .enumerate()
            .filter_map(|(b, v)| v.map(|v| (b, v)))
            .map(|(b, v)| {
                let x0 = b as f64 + 0.1 + k as f64 * bar;
                Rectangle::new([(x0, 0.0), (x0 + bar * 0.92, v)], color.filled())
            })
            .collect();
        chart
            .draw_series(bars)?
            .label(s.name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], color.filled()));
        // The value above each bar.
        let value_style = TextStyle::from((FONT, 13).into_font()).pos(Pos::new(HPos::Center, VPos::Bottom));
        for (b, v) in s.values.iter().enumerate() {
            if let Some(v) = v {
                let x = b as f64 + 0.1 + (k as f64 + 0.46) * bar;
                chart.draw_series(std::iter::once(Text::new(format!("{v:.2}"), (x, *v), value_style.clone())))?;
            }
        }
    }
    // Bin names under the x axis, at the bin centres.
    let bin_style = TextStyle::from((FONT, 16).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
    for (b, name) in DISTANCE_BINS.iter().enumerate() {
        let (px, py) = chart.backend_coord(&(b as f64 + 0.5, 0.0));
        root.draw(&Text::new(name.to_string(), (px, py + 10), bin_style.clone()))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FONT, 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png_with_bars() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("mae.png");
        let series = [
            Series { name: "nearest/noisy".into(), values: [Some(0.5), Some(1.5), None] },
            Series { name: "ipbasic/noisy".into(), values: [Some(0.4), Some(1.0), Some(2.0)] },
        ];
        plot_by_distance(&p, "depth MAE by distance", "MAE (m)", &series).unwrap();
        let img = image::open(&p).unwrap().into_rgb8();
        assert_eq!(img.dimensions(), SIZE);
        // Some pixels carry the first series' colour (the bars), and some are dark (text, axes).
        let c = Palette99::pick(0).to_rgba();
        let bar = img.pixels().filter(|px| px.0 == [c.0, c.1, c.2]).count();
        let dark = img.pixels().filter(|px| px.0.iter().all(|v| *v < 60)).count();
        assert!(bar > 1000, "{bar} bar pixels");
        assert!(dark > 500, "{dark} dark pixels");
        // Nothing to draw is still a valid (empty) chart.
        plot_by_distance(&p, "empty", "MAE (m)", &[]).unwrap();
    }
}
