//! Pictures, drawn with plotters into an RGB buffer and saved as PNG: the
//! eval bar chart (`bars`), the degradation curve (`curve`) and one densified
//! frame (`scene`: the camera view in `camera`, the bird's-eye view in `bev`,
//! depth colours in `colormap`).
//! Text uses DejaVu Sans from the `dejavu` crate through plotters'
//! `ab_glyph` backend, so no system font is needed.

pub mod bars;
pub mod bev;
pub mod camera;
pub mod canvas;
pub mod colormap;
pub mod curve;
pub mod scene;

pub use scene::{plot_scene, Focus, Layout, Scene};

use anyhow::Context;
use plotters::style::FontStyle;
use std::path::Path;

/// The family name every picture asks plotters for.
pub const FONT: &str = "sans-serif";

/// Registers the bundled DejaVu Sans as [`FONT`] (idempotent).
pub fn register_font() -> anyhow::Result<()> {
    plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
        .map_err(|_| anyhow::anyhow!("the bundled DejaVu Sans font did not load"))
}

/// Writes a `w` x `h` RGB buffer as PNG, compressed hard (the pictures go
/// in the repository: the frame pictures shrink by about a third).
pub fn save_png(path: &Path, w: u32, h: u32, rgb: Vec<u8>) -> anyhow::Result<()> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    if rgb.len() != w as usize * h as usize * 3 {
        anyhow::bail!("plot buffer size: {} bytes for {w}x{h}", rgb.len());
    }
    let file = std::fs::File::create(path).with_context(|| format!("writing {}", path.display()))?;
    let encoder =
        PngEncoder::new_with_quality(std::io::BufWriter::new(file), CompressionType::Best, FilterType::Adaptive);
    encoder
        .write_image(&rgb, w, h, image::ExtendedColorType::Rgb8)
        .with_context(|| format!("writing {}", path.display()))
}
