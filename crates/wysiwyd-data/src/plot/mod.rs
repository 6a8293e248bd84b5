//! Pictures, drawn with plotters into an RGB buffer and saved as PNG: the
//! eval bar chart (`bars`) and one densified frame (`scene`: the camera view
//! in `camera`, the bird's-eye view in `bev`, depth colours in `colormap`).
//! Text uses DejaVu Sans from the `dejavu` crate through plotters'
//! `ab_glyph` backend, so no system font is needed.

pub mod bars;
pub mod bev;
pub mod camera;
pub mod canvas;
pub mod colormap;
pub mod scene;

pub use scene::{plot_scene, Layout, Scene};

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

/// Writes a `w` x `h` RGB buffer as PNG.
pub fn save_png(path: &Path, w: u32, h: u32, rgb: Vec<u8>) -> anyhow::Result<()> {
    let img = image::RgbImage::from_raw(w, h, rgb).context("plot buffer size")?;
    img.save_with_format(path, image::ImageFormat::Png).with_context(|| format!("writing {}", path.display()))
}
