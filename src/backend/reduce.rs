//! Deterministic reductions (trees, no atomics).
use super::View;
use crate::Result;

pub trait ReduceOps {
    /// `out[b] (+)= scale * sum_{i, j} x[i, b, j]`, with `x` viewed as `[outer, mid, inner]`.
    /// Column sums of a `[rows, cols]` matrix are `(rows, cols, 1)`; a total is `(1, 1, len)`;
    /// a conv bias gradient over `[n, c, hw]` is `(n, c, hw)`.
    fn sum_axes(&mut self, x: View, out: View, axes: Axes, scale: f32, acc: bool) -> Result<()>;
}

/// `x` viewed as `[outer, mid, inner]`, summed over `outer` and `inner`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Axes {
    pub outer: usize,
    pub mid: usize,
    pub inner: usize,
}

impl Axes {
    /// Column sums of a `[rows, cols]` matrix.
    pub fn columns(rows: usize, cols: usize) -> Self {
        Self {
            outer: rows,
            mid: cols,
            inner: 1,
        }
    }
    /// The total of `len` values.
    pub fn total(len: usize) -> Self {
        Self {
            outer: 1,
            mid: 1,
            inner: len,
        }
    }
}
