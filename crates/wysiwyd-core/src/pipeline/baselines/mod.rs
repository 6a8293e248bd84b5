//! Geometric baselines selectable per request: nearest and ipbasic. Both
//! densify exactly the pixels MDCNet densifies (`super::grid`), so the three
//! methods compare vertex for vertex.

#[cfg(test)]
mod bench;
pub mod ipbasic;
pub mod nearest;
