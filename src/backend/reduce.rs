//! Deterministic reductions (trees, no atomics).
use super::View;
use crate::Result;

pub trait ReduceOps {
    /// `out[b] (+)= scale * sum_{i, j} x[i, b, j]`, with `x` viewed as `[outer, mid, inner]`.
    /// Column sums of a `[rows, cols]` matrix are `(rows, cols, 1)`; a total is `(1, 1, len)`;
    /// a conv bias gradient over `[n, c, hw]` is `(n, c, hw)`.
    #[allow(clippy::too_many_arguments)]
    fn sum_axes(
        &mut self,
        x: View,
        out: View,
        outer: usize,
        mid: usize,
        inner: usize,
        scale: f32,
        acc: bool,
    ) -> Result<()>;
}
