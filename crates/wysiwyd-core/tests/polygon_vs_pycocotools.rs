//! Our polygon rasteriser against pycocotools on 300 random polygons
//! (`tests/data/polygon_vectors.json`, written offline by
//! `tests/data/gen_polygon_vectors.py` from `mask.frPyObjects` + `decode`).
//!
//! The two rules differ on purpose (see `masks::polygon`): we take a pixel
//! when its centre is inside the outline (even-odd), pycocotools' `frPoly`
//! rounds the vertices to a 1/5-pixel grid, traces the edges on that grid
//! and samples each column on it. So a pixel may differ only where the
//! outline passes close to its centre: every pixel that differs has its
//! centre within [`TOLERANCE_PX`] of the outline, and every other pixel
//! agrees exactly.

use serde::Deserialize;
use wysiwyd_core::masks::{decode_compressed, rasterize_polygons, Mask};

/// How far from the outline a pixel centre may be and still differ:
/// pycocotools moves a vertex by up to 0.1 px in x and in y (0.14 px) when
/// it rounds it to the 1/5 grid, and its traced edge and column samples sit
/// on that grid too (up to 0.1 px more). Over the 300 vectors the farthest
/// differing centre is 0.16 px from the outline.
const TOLERANCE_PX: f64 = 0.25;

#[derive(Deserialize)]
struct Vectors {
    pycocotools: String,
    vectors: Vec<Vector>,
}

#[derive(Deserialize)]
struct Vector {
    width: u32,
    height: u32,
    polygon: Vec<f32>,
    counts: String,
}

fn vectors() -> Vectors {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/polygon_vectors.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Distance from `(px, py)` to the closed outline `xy`.
fn distance_to_outline(xy: &[f32], px: f64, py: f64) -> f64 {
    let n = xy.len() / 2;
    let pt = |k: usize| (f64::from(xy[2 * (k % n)]), f64::from(xy[2 * (k % n) + 1]));
    (0..n)
        .map(|k| {
            let ((ax, ay), (bx, by)) = (pt(k), pt(k + 1));
            let (dx, dy) = (bx - ax, by - ay);
            let len2 = dx * dx + dy * dy;
            let t = if len2 == 0.0 { 0.0 } else { (((px - ax) * dx + (py - ay) * dy) / len2).clamp(0.0, 1.0) };
            (px - ax - t * dx).hypot(py - ay - t * dy)
        })
        .fold(f64::INFINITY, f64::min)
}

fn ok(r: wysiwyd_core::error::Result<Mask>) -> Mask {
    r.unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn rasteriser_agrees_with_pycocotools_away_from_the_outline() {
    let doc = vectors();
    assert!(doc.vectors.len() >= 300, "{} vectors", doc.vectors.len());
    let (mut pixels, mut differ, mut exact, mut worst) = (0usize, 0usize, 0usize, 0.0f64);
    for (i, v) in doc.vectors.iter().enumerate() {
        let ours = ok(rasterize_polygons(std::slice::from_ref(&v.polygon), v.width, v.height));
        let theirs = ok(decode_compressed(v.height, v.width, &v.counts));
        let mut same = true;
        for y in 0..v.height {
            for x in 0..v.width {
                let (a, b) = (ours.contains(x.into(), y.into()), theirs.contains(x.into(), y.into()));
                pixels += usize::from(a || b);
                if a != b {
                    let d = distance_to_outline(&v.polygon, f64::from(x) + 0.5, f64::from(y) + 0.5);
                    worst = worst.max(d);
                    assert!(
                        d <= TOLERANCE_PX,
                        "vector {i} ({}x{}): pixel ({x}, {y}) is {d:.3} px from the outline, ours {a}, pycocotools {b}",
                        v.width,
                        v.height
                    );
                    differ += 1;
                    same = false;
                }
            }
        }
        exact += usize::from(same);
    }
    println!(
        "pycocotools {}: {exact}/{} masks identical, {differ} of {pixels} pixels differ, farthest {worst:.3} px",
        doc.pycocotools,
        doc.vectors.len()
    );
    // Boundary pixels only: a few percent of the set pixels, not a shifted mask.
    assert!(differ * 20 < pixels, "{differ} of {pixels} pixels differ");
}
