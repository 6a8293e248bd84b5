//! `wysiwyd eval --degrade-plot`: pooled depth MAE against the per-frame
//! model-time budget, one line per selection rule.

use super::{register_font, save_png, FONT};
use plotters::prelude::*;
use std::path::Path;

const SIZE: (u32, u32) = (900, 560);

/// One rule's curve: (budget ms, MAE m) in budget order.
#[derive(Clone, Debug)]
pub struct Line {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// Draws the lines into `path` (PNG).
pub fn plot_curve(path: &Path, title: &str, lines: &[Line]) -> anyhow::Result<()> {
    register_font()?;
    let (w, h) = SIZE;
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    draw(&mut buf, title, lines).map_err(|e| anyhow::anyhow!("drawing {}: {e}", path.display()))?;
    save_png(path, w, h, buf)
}

fn draw(buf: &mut [u8], title: &str, lines: &[Line]) -> Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::with_buffer(buf, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let all = || lines.iter().flat_map(|l| l.points.iter());
    let x_max = all().map(|p| p.0).fold(0.0f64, f64::max).max(1.0);
    let y_max = all().map(|p| p.1).fold(0.0f64, f64::max);
    let y_min = all().map(|p| p.1).fold(y_max, f64::min);
    let pad = ((y_max - y_min) * 0.08).max(0.01);
    let (y0, y1) = ((y_min - pad).max(0.0), y_max + pad);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 22))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0f64..x_max, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("model-time budget per frame (ms)")
        .y_desc("depth MAE (m)")
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .draw()?;
    for (k, l) in lines.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        let style = ShapeStyle { color, filled: false, stroke_width: 2 };
        chart
            .draw_series(std::iter::once(PathElement::new(l.points.clone(), style)))?
            .label(l.name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
        chart.draw_series(l.points.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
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
    fn writes_a_png_with_lines() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("curve.png");
        let lines = [
            Line { name: "admission".into(), points: vec![(0.0, 0.9), (10.0, 0.5), (20.0, 0.35)] },
            Line { name: "random".into(), points: vec![(0.0, 0.9), (10.0, 0.7), (20.0, 0.35)] },
        ];
        plot_curve(&p, "MAE vs budget", &lines).unwrap();
        let img = image::open(&p).unwrap().into_rgb8();
        assert_eq!(img.dimensions(), SIZE);
        let c = Palette99::pick(0).to_rgba();
        let line = img.pixels().filter(|px| px.0 == [c.0, c.1, c.2]).count();
        assert!(line > 200, "{line} line pixels");
        plot_curve(&p, "empty", &[]).unwrap();
    }
}
