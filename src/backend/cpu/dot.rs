//! The products the `gemm` crate would give to its dot-product or matrix-vector kernels, summed
//! here in the order of its AVX-512 kernels on every CPU.
//!
//! Those kernels sum across the vector's lanes (16 with AVX-512, 8 with AVX2, 4 with NEON), so the
//! crate's bits there depend on the ISA; its blocked kernels do not (docs/reproducibility.md).
//! These are the sums an AVX-512 machine gets from the crate, fused multiply-add for fused
//! multiply-add, so runs keep the bits they had on one.
use super::{Scalar, Strided};

const LANES: usize = 16;
/// The dot-product kernel's depth block.
const DOT_KC: usize = 1024;

/// The AVX-512 kernels' sum of 16 lanes: halves, quarters, then (0 + 2) + (1 + 3).
#[inline(always)]
fn reduce<T: Scalar>(x: &[T; LANES]) -> T {
    let y: [T; 8] = std::array::from_fn(|i| x[i] + x[i + 8]);
    let z: [T; 4] = std::array::from_fn(|i| y[i] + y[i + 4]);
    (z[0] + z[2]) + (z[1] + z[3])
}

/// `sum a[d] b[d]` over `k` (at most one block) as the dot-product kernel sums it: 16 lanes, the
/// last chunk padded with zeros, then [`reduce`].
///
/// # Safety
/// `a` and `b` must hold `k` elements each.
#[inline(always)]
unsafe fn dot_block<T: Scalar>(a: *const T, b: *const T, k: usize) -> T {
    let mut acc = [T::zero(); LANES];
    let mut d = 0;
    while d < k {
        for (l, s) in acc.iter_mut().enumerate() {
            let (x, y) = if d + l < k {
                (*a.add(d + l), *b.add(d + l))
            } else {
                (T::zero(), T::zero())
            };
            *s = x.mul_add(y, *s);
        }
        d += LANES;
    }
    reduce(&acc)
}

/// `sum a[d] b[d]` over `k` as the matrix-vector kernel sums it: eight 16-lane accumulators over
/// chunks of 128, added pairwise, then chunks of 16, the lanes added in order, the rest one by one.
///
/// # Safety
/// `a` and `b` must hold `k` elements each.
#[inline(always)]
unsafe fn gemv_dot<T: Scalar>(a: *const T, b: *const T, k: usize) -> T {
    let mut acc = [[T::zero(); LANES]; 8];
    let mut d = 0;
    while d + 8 * LANES <= k {
        for (j, v) in acc.iter_mut().enumerate() {
            for (l, s) in v.iter_mut().enumerate() {
                let i = d + j * LANES + l;
                *s = (*a.add(i)).mul_add(*b.add(i), *s);
            }
        }
        d += 8 * LANES;
    }
    let add =
        |x: &[T; LANES], y: &[T; LANES]| -> [T; LANES] { std::array::from_fn(|l| x[l] + y[l]) };
    let (s01, s23) = (add(&acc[0], &acc[1]), add(&acc[2], &acc[3]));
    let (s45, s67) = (add(&acc[4], &acc[5]), add(&acc[6], &acc[7]));
    let mut v = add(&add(&s01, &s23), &add(&s45, &s67));
    while d + LANES <= k {
        for (l, s) in v.iter_mut().enumerate() {
            *s = (*a.add(d + l)).mul_add(*b.add(d + l), *s);
        }
        d += LANES;
    }
    let mut s = v[0];
    for &x in &v[1..] {
        s = s + x;
    }
    while d < k {
        s = (*a.add(d)).mul_add(*b.add(d), s);
        d += 1;
    }
    s
}

/// One product's arguments, as [`Scalar::gemm`] takes them.
#[derive(Clone, Copy)]
pub struct Product<T> {
    pub shape: (usize, usize, usize),
    pub alpha: T,
    pub a: Strided<*const T>,
    pub b: Strided<*const T>,
    pub beta: T,
    pub c: Strided<*mut T>,
}

/// `c = alpha a b + beta c` (as [`Scalar::gemm`]) when the crate would take a lane-summing kernel:
/// both operands contiguous in depth and either m n <= 256 (its dot-product kernel) or, deeper
/// than 2, a side of 1 (its matrix-vector kernel). Returns false, doing nothing, otherwise.
///
/// # Safety
/// As [`Scalar::gemm`].
pub unsafe fn lane_free<T: Scalar>(p: Product<T>) -> bool {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("fma") {
        return lane_free_fma(p);
    }
    lane_free_body(p)
}

/// [`lane_free_body`] compiled with hardware FMA (the same bits as a library `fma`, faster).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "fma")]
unsafe fn lane_free_fma<T: Scalar>(p: Product<T>) -> bool {
    lane_free_body(p)
}

#[inline(always)]
unsafe fn lane_free_body<T: Scalar>(p: Product<T>) -> bool {
    let Product {
        shape: (m, k, n),
        alpha,
        a,
        b,
        beta,
        c,
    } = p;
    if m == 0 || n == 0 || k == 0 || a.cs != 1 || b.rs != 1 {
        return false;
    }
    let dot_kernel = m * n <= 256;
    if !dot_kernel && !(k > 2 && (m == 1 || n == 1)) {
        return false;
    }
    for i in 0..m {
        for j in 0..n {
            let (ai, bj) = (
                a.ptr.offset(i as isize * a.rs),
                b.ptr.offset(j as isize * b.cs),
            );
            let dst = c.ptr.offset(i as isize * c.rs + j as isize * c.cs);
            if dot_kernel {
                // Depth blocks of 1024, each added to what the ones before left.
                let mut d0 = 0;
                while d0 < k {
                    let kb = DOT_KC.min(k - d0);
                    let r = dot_block(ai.add(d0), bj.add(d0), kb);
                    let keep = if d0 == 0 { beta } else { T::one() };
                    *dst = if keep == T::zero() {
                        alpha * r
                    } else if keep == T::one() {
                        alpha.mul_add(r, *dst)
                    } else {
                        alpha * r + keep * *dst
                    };
                    d0 += kb;
                }
            } else {
                let s = gemv_dot(ai, bj, k);
                *dst = if beta == T::zero() {
                    s * alpha
                } else {
                    s * alpha + *dst * beta
                };
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    fn s<P>(ptr: P, rs: isize, cs: isize) -> Strided<P> {
        Strided { ptr, rs, cs }
    }

    /// [`lane_free`] on row-major `a` (m x k), `b` stored contiguous in depth (column j at j k)
    /// and row-major `c`, with alpha 1.
    fn ours(m: usize, k: usize, n: usize, beta: f32, a: &[f32], b: &[f32], c: &mut [f32]) -> bool {
        // SAFETY: the strides describe the buffers, which the callers size m k, k n and m n.
        unsafe {
            lane_free(Product {
                shape: (m, k, n),
                alpha: 1.0,
                a: s(a.as_ptr(), k as isize, 1),
                b: s(b.as_ptr(), 1, k as isize),
                beta,
                c: s(c.as_mut_ptr(), n as isize, 1),
            })
        }
    }

    /// `c = a b + beta c` through [`lane_free`], or None where it passes the product on.
    fn product(m: usize, k: usize, n: usize, beta: f32, seed: u64) -> Option<(Vec<f32>, Vec<f64>)> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        // b is k x n stored contiguous in depth (column j at j k): both operands dot-product ready.
        let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let c0: Vec<f32> = (0..m * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut c = c0.clone();
        let done = ours(m, k, n, beta, &a, &b, &mut c);
        let want = (0..m * n)
            .map(|ij| {
                let (i, j) = (ij / n, ij % n);
                let dot: f64 = (0..k)
                    .map(|d| a[i * k + d] as f64 * b[j * k + d] as f64)
                    .sum();
                dot + beta as f64 * c0[ij] as f64
            })
            .collect();
        done.then_some((c, want))
    }

    #[test]
    fn lane_free_sums_are_the_product_on_both_kernels_paths() {
        // Dot-product kernel (m n <= 256): tails, a depth over one 1024 block, accumulating.
        // Matrix-vector (a side of 1): chunks of 128 and 16 and a scalar tail.
        for (m, k, n, beta) in [
            (3, 37, 5, 0.0),
            (8, 512, 8, 1.0),
            (1, 2500, 50, 0.0),
            (16, 16, 16, 1.0),
            (300, 1000, 1, 0.0),
            (1, 219, 400, 1.0),
        ] {
            let (got, want) = product(m, k, n, beta, 5).expect("a lane-summing shape");
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (*g as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()),
                    "{m}x{k}x{n}: {g} vs {w}"
                );
            }
        }
        // Blocked shapes, and a side of 1 but only 2 deep, stay with the crate.
        assert!(product(20, 64, 20, 0.0, 1).is_none());
        assert!(product(300, 2, 1, 0.0, 1).is_none());
    }

    /// On a CPU with AVX-512, the crate's own kernels give these bits: the sums are its sums.
    #[test]
    fn lane_free_sums_equal_the_crates_avx512_kernels() {
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx512f") {
            for (m, k, n, beta) in [(8, 512, 8, 1.0), (1, 2500, 50, 0.0), (300, 1000, 1, 1.0)] {
                let mut rng = rand::rngs::StdRng::seed_from_u64(9);
                let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
                let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let c0: Vec<f32> = (0..m * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let (mut mine, mut crates) = (c0.clone(), c0);
                assert!(ours(m, k, n, beta, &a, &b, &mut mine));
                // SAFETY: the strides describe the buffers above.
                unsafe {
                    gemm::gemm(
                        m,
                        n,
                        k,
                        crates.as_mut_ptr(),
                        1,
                        n as isize,
                        beta != 0.0,
                        a.as_ptr(),
                        1,
                        k as isize,
                        b.as_ptr(),
                        k as isize,
                        1,
                        beta,
                        1.0,
                        false,
                        false,
                        false,
                        gemm::Parallelism::None,
                    );
                }
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&mine), bits(&crates), "{m}x{k}x{n}");
            }
        }
    }
}
