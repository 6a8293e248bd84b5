//! `--plot`: two panels in one PNG. Left, client p50 latency (and p99,
//! thinner) against throughput, one line per transport, each point
//! labelled with its load level. Right, one stacked bar per level of the
//! server's median stage times, against the paper's 58 ms (RTX 3090) line,
//! with the client's p50 marked on each bar. DejaVu Sans from the `dejavu`
//! crate, as `wysiwyd eval --plot` draws.

use crate::report::Level;
use anyhow::Context;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

pub const SIZE: (u32, u32) = (1280, 540);
const FONT: &str = "sans-serif";
/// The paper's per-frame time for both networks on an RTX 3090.
pub const PAPER_MS: f64 = 58.0;

/// Stacked segments: (legend, stages summed).
const SEGMENTS: [(&str, &[&str]); 7] = [
    ("receive+decode+frustum+split", &["receive", "decode", "frustum", "split"]),
    ("IFST queue", &["ifst_queue"]),
    ("IFST compute", &["ifst_compute"]),
    ("mesh", &["mesh"]),
    ("MDCNet queue", &["mdcnet_queue"]),
    ("MDCNet compute", &["mdcnet_compute"]),
    ("unproject+encode", &["unproject", "encode"]),
];

fn short(transport: &str) -> &'static str {
    match transport {
        "grpc-unary" => "U",
        "grpc-stream" => "S",
        "http-protobuf" => "HP",
        "http-json" => "HJ",
        _ => "?",
    }
}

/// `U4` (unary, 4 in flight) or `S@20` (stream, 20 requests/s).
pub fn bar_label(l: &Level) -> String {
    match (l.concurrency, l.rate) {
        (Some(c), _) => format!("{}{c}", short(l.transport)),
        (None, Some(r)) => format!("{}@{r}", short(l.transport)),
        _ => short(l.transport).to_string(),
    }
}

fn register_font() -> anyhow::Result<()> {
    plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
        .map_err(|_| anyhow::anyhow!("the bundled DejaVu Sans font did not load"))
}

/// Draws both panels into `path` (PNG). `title` goes above them.
pub fn plot(path: &Path, title: &str, levels: &[Level]) -> anyhow::Result<()> {
    register_font()?;
    let (w, h) = SIZE;
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    draw(&mut buf, title, levels).map_err(|e| anyhow::anyhow!("drawing {}: {e}", path.display()))?;
    let img = image::RgbImage::from_raw(w, h, buf).context("plot buffer size")?;
    img.save_with_format(path, image::ImageFormat::Png).with_context(|| format!("writing {}", path.display()))
}

fn finite(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

fn draw(buf: &mut [u8], title: &str, levels: &[Level]) -> Result<(), Box<dyn std::error::Error>> {
    let full = BitMapBackend::with_buffer(buf, SIZE).into_drawing_area();
    full.fill(&WHITE)?;
    let root = full.titled(title, (FONT, 20))?;
    let (left, right) = root.split_horizontally(SIZE.0 * 45 / 100);

    // Left: latency against throughput.
    let mut transports: Vec<&str> = Vec::new();
    for l in levels {
        if !transports.contains(&l.transport) {
            transports.push(l.transport);
        }
    }
    let x_max = levels.iter().map(|l| finite(l.throughput_fps)).fold(0.0, f64::max).max(1.0) * 1.15;
    let y_max = levels.iter().map(|l| finite(l.p99_ms)).fold(0.0, f64::max).max(1.0) * 1.15;
    let mut chart = ChartBuilder::on(&left)
        .caption("client latency vs throughput (p50 thick, p99 thin)", (FONT, 16))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)?;
    chart
        .configure_mesh()
        // No minor grid: it would cost more PNG bytes than it helps reading.
        .light_line_style(WHITE)
        .x_desc("served frames / s")
        .y_desc("latency (ms)")
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .draw()?;
    for (k, t) in transports.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        let pts: Vec<&Level> = levels.iter().filter(|l| l.transport == *t).collect();
        let p50: Vec<(f64, f64)> = pts.iter().map(|l| (finite(l.throughput_fps), finite(l.p50_ms))).collect();
        let p99: Vec<(f64, f64)> = pts.iter().map(|l| (finite(l.throughput_fps), finite(l.p99_ms))).collect();
        chart
            .draw_series(std::iter::once(PathElement::new(p50.clone(), color.stroke_width(3))))?
            .label(*t)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(3)));
        chart.draw_series(std::iter::once(PathElement::new(p99, color.stroke_width(1))))?;
        chart.draw_series(p50.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
        let style = TextStyle::from((FONT, 12).into_font()).pos(Pos::new(HPos::Left, VPos::Bottom));
        for (l, p) in pts.iter().zip(&p50) {
            chart.draw_series(std::iter::once(Text::new(l.load_label(), *p, style.clone())))?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;

    // Right: stacked stage medians per level.
    let n = levels.len().max(1);
    let tallest = levels
        .iter()
        .map(|l| {
            let stacked: f64 = SEGMENTS.iter().flat_map(|(_, s)| s.iter()).map(|s| l.stages_p50_ms.get(s)).sum();
            stacked.max(finite(l.p50_ms))
        })
        .fold(PAPER_MS, f64::max);
    // Headroom for the legend (eight rows) above the bars.
    let y_max = tallest * 1.6;
    let mut chart = ChartBuilder::on(&right)
        .caption("server stages (median) per level; black tick = client p50", (FONT, 16))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..n as f64, 0.0..y_max)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .light_line_style(WHITE)
        .x_labels(0)
        .y_desc("ms per frame")
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .draw()?;
    for (k, (name, stages)) in SEGMENTS.iter().enumerate() {
        let color = Palette99::pick(k + 3).to_rgba();
        let bars: Vec<Rectangle<(f64, f64)>> = levels
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let below: f64 =
                    SEGMENTS.iter().take(k).flat_map(|(_, s)| s.iter()).map(|s| l.stages_p50_ms.get(s)).sum();
                let height: f64 = stages.iter().map(|s| l.stages_p50_ms.get(s)).sum();
                Rectangle::new([(i as f64 + 0.15, below), (i as f64 + 0.85, below + height)], color.filled())
            })
            .collect();
        chart
            .draw_series(bars)?
            .label(*name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], color.filled()));
    }
    let ticks = levels.iter().enumerate().map(|(i, l)| {
        PathElement::new(
            vec![(i as f64 + 0.05, finite(l.p50_ms)), (i as f64 + 0.95, finite(l.p50_ms))],
            BLACK.stroke_width(3),
        )
    });
    chart.draw_series(ticks)?;
    let red = RGBColor(200, 30, 30);
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(0.0, PAPER_MS), (n as f64, PAPER_MS)],
            red.stroke_width(2),
        )))?
        .label("paper: 58 ms (both networks, RTX 3090)")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], red.stroke_width(2)));
    let label_style = TextStyle::from((FONT, 12).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
    for (i, l) in levels.iter().enumerate() {
        let (px, py) = chart.backend_coord(&(i as f64 + 0.5, 0.0));
        full.draw(&Text::new(bar_label(l), (px, py + 6), label_style.clone()))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FONT, 12))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    full.present()?;
    Ok(())
}
