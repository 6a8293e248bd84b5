//! MVP-style virtual points: every sampled mask pixel takes the depth of the
//! nearest projected lidar point of the same mask (in the image plane).

use crate::pipeline::frustum::Frustum;
use crate::pipeline::grid::Grid;
use crate::pipeline::knn::KdTree;

/// `(u, v, z)` per `V2` pixel (`grid`, the mask's lattice): the pixel centre and the camera depth (m) of
/// the frustum point nearest to it; empty for an empty frustum.
pub fn nearest(grid: &Grid, frustum: &Frustum) -> Vec<(f32, f32, f32)> {
    if frustum.is_empty() {
        return Vec::new();
    }
    let tree = KdTree::new(&frustum.pixel);
    grid.pixels
        .iter()
        .filter_map(|&(x, y)| {
            let (u, v) = (x as f32 + 0.5, y as f32 + 0.5);
            let row = tree.nearest(&[u, v])?;
            frustum.cam.get(row as usize).map(|c| (u, v, c[2]))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::masks::Mask;

    fn nearest(mask: &Mask, f: &Frustum) -> Vec<(f32, f32, f32)> {
        super::nearest(&crate::pipeline::grid::lattice(mask), f)
    }

    #[test]
    fn each_pixel_takes_its_nearest_point() {
        let mask = Mask { x0: 0, y0: 0, width: 4, height: 1, bits: vec![true; 4] };
        let f = Frustum {
            point_index: vec![7, 9],
            cam: vec![[0.0, 0.0, 10.0], [0.0, 0.0, 20.0]],
            pixel: vec![[0.2, 0.5], [3.9, 0.5]],
        };
        // Centres 0.5 1.5 | 2.5 3.5: the first two are nearer 0.2, the last two nearer 3.9.
        let got = nearest(&mask, &f);
        assert_eq!(got, vec![(0.5, 0.5, 10.0), (1.5, 0.5, 10.0), (2.5, 0.5, 20.0), (3.5, 0.5, 20.0)]);
        assert!(nearest(&mask, &Frustum::default()).is_empty());
    }
}
