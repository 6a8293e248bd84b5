//! Packing per-instance rows into zero-padded `[B, P, ...]` tensors, and
//! reading `[B, P]` outputs back per instance.
//!
//! Padding follows the contract: padding rows are zero in every tensor
//! (index 0 in index tensors, `valid = 0`). Index values are also clamped
//! into their instance's real rows here, so a preprocessing bug can at worst
//! give a wrong answer for that instance, never an out-of-range gather that
//! fails the whole shared batch.

use crate::error::{Error, Result};
use ndarray::{ArrayD, Axis, IxDyn};

fn shaped<T>(shape: &[usize], data: Vec<T>) -> Result<ArrayD<T>> {
    ArrayD::from_shape_vec(IxDyn(shape), data).map_err(|e| Error::internal(format!("cannot shape a batch tensor: {e}")))
}

/// `[B, P, K]` from each item's first `lens[i]` rows.
pub fn rows3<T: Copy + Default, const K: usize>(items: &[&[[T; K]]], lens: &[usize], p: usize) -> Result<ArrayD<T>> {
    let b = items.len();
    let mut data = vec![T::default(); b * p * K];
    if p > 0 && K > 0 {
        for ((chunk, rows), &len) in data.chunks_exact_mut(p * K).zip(items).zip(lens) {
            for (dst, row) in chunk.chunks_exact_mut(K).zip(rows.iter().take(len)) {
                dst.copy_from_slice(row);
            }
        }
    }
    shaped(&[b, p, K], data)
}

/// `[B, P, K]` index tensor whose values must lie in `0..limits[i]`; others become 0.
pub fn index3<const K: usize>(
    items: &[&[[i64; K]]],
    lens: &[usize],
    limits: &[usize],
    p: usize,
) -> Result<ArrayD<i64>> {
    let mut a = rows3(items, lens, p)?;
    for (mut item, &limit) in a.axis_iter_mut(Axis(0)).zip(limits) {
        item.mapv_inplace(|v| if v >= 0 && (v as u64) < limit as u64 { v } else { 0 });
    }
    Ok(a)
}

/// `[B, P]` index tensor whose values must lie in `0..limit`; others become 0.
pub fn index2(items: &[&[i64]], lens: &[usize], limit: usize, p: usize) -> Result<ArrayD<i64>> {
    let mut a = rows2(items, lens, p)?;
    a.mapv_inplace(|v| if v >= 0 && (v as u64) < limit as u64 { v } else { 0 });
    Ok(a)
}

/// `[B, P]` from each item's first `lens[i]` values.
pub fn rows2<T: Copy + Default>(items: &[&[T]], lens: &[usize], p: usize) -> Result<ArrayD<T>> {
    let b = items.len();
    let mut data = vec![T::default(); b * p];
    if p > 0 {
        for ((chunk, vals), &len) in data.chunks_exact_mut(p).zip(items).zip(lens) {
            for (dst, v) in chunk.iter_mut().zip(vals.iter().take(len)) {
                *dst = *v;
            }
        }
    }
    shaped(&[b, p], data)
}

/// `[B, P]` with 1 on each item's first `lens[i]` rows.
pub fn valid(lens: &[usize], p: usize) -> Result<ArrayD<f32>> {
    let mut data = vec![0.0f32; lens.len() * p];
    if p > 0 {
        for (chunk, &len) in data.chunks_exact_mut(p).zip(lens) {
            chunk.iter_mut().take(len).for_each(|v| *v = 1.0);
        }
    }
    shaped(&[lens.len(), p], data)
}

/// `[B, K]` from one fixed-size row per item.
pub fn per_item<const K: usize>(items: &[[f32; K]]) -> Result<ArrayD<f32>> {
    shaped(&[items.len(), K], items.iter().flatten().copied().collect())
}

/// Splits a `[B, P]` output into each item's first `lens[i]` values.
pub fn split2(name: &str, out: &ArrayD<f32>, lens: &[usize]) -> Result<Vec<Vec<f32>>> {
    let shape = out.shape();
    let p = match shape {
        [b, p] if *b == lens.len() => *p,
        _ => return Err(Error::internal(format!("output `{name}` has shape {shape:?}, expected [{}, P]", lens.len()))),
    };
    if let Some(&len) = lens.iter().find(|&&len| len > p) {
        return Err(Error::internal(format!("output `{name}` has {p} columns, an instance needs {len}")));
    }
    Ok(out.outer_iter().zip(lens).map(|(row, &len)| row.iter().take(len).copied().collect()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pads_with_zeros_and_marks_valid() {
        let a: &[[f32; 2]] = &[[1.0, 2.0], [3.0, 4.0]];
        let b: &[[f32; 2]] = &[[5.0, 6.0]];
        let t = rows3(&[a, b], &[2, 1], 3).unwrap();
        assert_eq!(t.shape(), &[2, 3, 2]);
        assert_eq!(t.iter().copied().collect::<Vec<_>>(), vec![1., 2., 3., 4., 0., 0., 5., 6., 0., 0., 0., 0.]);
        let v = valid(&[2, 1], 3).unwrap();
        assert_eq!(v.iter().copied().collect::<Vec<_>>(), vec![1., 1., 0., 1., 0., 0.]);
        // A declared length shorter than the rows wins.
        let t = rows2::<i64>(&[&[7, 8, 9]], &[2], 4).unwrap();
        assert_eq!(t.iter().copied().collect::<Vec<_>>(), vec![7, 8, 0, 0]);
    }

    #[test]
    fn out_of_range_indices_become_zero() {
        let a: &[[i64; 3]] = &[[0, 1, 2], [-1, 5, 1]];
        let t = index3(&[a], &[2], &[2], 2).unwrap();
        assert_eq!(t.iter().copied().collect::<Vec<_>>(), vec![0, 1, 0, 0, 0, 1]);
    }

    #[test]
    fn split_checks_shape() {
        let out = ArrayD::from_shape_vec(IxDyn(&[2, 3]), vec![1., 2., 3., 4., 5., 6.]).unwrap();
        assert_eq!(split2("x", &out, &[1, 3]).unwrap(), vec![vec![1.], vec![4., 5., 6.]]);
        assert!(split2("x", &out, &[1]).is_err());
        assert!(split2("x", &out, &[1, 4]).is_err());
    }
}
