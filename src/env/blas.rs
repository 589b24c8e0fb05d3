//! numpy's short dot products and norms, bit for bit (docs/environments.md#numpy-dot-products).
//!
//! dm_control computes distances (`np.linalg.norm`), quaternion normalisation and humanoid's
//! egocentric extremities (`vector.dot(matrix)`) through numpy, which hands them to OpenBLAS.
//! OpenBLAS sums a dot product shorter than its vector block in index order, and whether that
//! sum fuses each multiply into the add depends on the kernel set it picked for the CPU: its
//! AVX-512 kernels (SkylakeX and later) are compiled to fuse, its AVX2 kernels (Haswell, Zen) do
//! not. A sum of the other kind differs in the last bit for about one vector in eight.
use std::sync::OnceLock;

/// Whether numpy's dot products fuse multiply and add on this CPU: an Intel CPU with AVX-512
/// (F, BW, DQ, VL), on which OpenBLAS runs its SkylakeX-family kernels. AMD CPUs have matched
/// the unfused sum on this project's machines.
pub fn numpy_dot_fused() -> bool {
    static FUSED: OnceLock<bool> = OnceLock::new();
    *FUSED.get_or_init(detect)
}

#[cfg(target_arch = "x86_64")]
fn detect() -> bool {
    let v = std::arch::x86_64::__cpuid(0);
    let intel = [v.ebx, v.edx, v.ecx] == [0x756e_6547, 0x4965_6e69, 0x6c65_746e]; // "GenuineIntel"
    intel
        && is_x86_feature_detected!("avx512f")
        && is_x86_feature_detected!("avx512bw")
        && is_x86_feature_detected!("avx512dq")
        && is_x86_feature_detected!("avx512vl")
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> bool {
    false
}

/// `a.dot(b)` for short vectors, as numpy computes it here.
pub fn dot(a: impl IntoIterator<Item = f64>, b: impl IntoIterator<Item = f64>) -> f64 {
    let pairs = a.into_iter().zip(b);
    if numpy_dot_fused() {
        pairs.fold(0.0, |acc, (x, y)| x.mul_add(y, acc))
    } else {
        pairs.fold(0.0, |acc, (x, y)| acc + x * y)
    }
}

/// `np.linalg.norm(v)`: the square root of `v.dot(v)`.
pub fn norm(v: &[f64]) -> f64 {
    dot(v.iter().copied(), v.iter().copied()).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dot_sums_in_index_order_with_or_without_fusing() {
        // (1 + e)^2 = 1 + 2e + e^2 rounds to 1 + 2e; the fused add keeps the e^2 until it
        // cancels against the -1, so the two modes give different, predictable results.
        let e = 2f64.powi(-30);
        let (a, b) = ([-1.0, 1.0 + e], [1.0, 1.0 + e]);
        let got = dot(a, b);
        let want = if numpy_dot_fused() {
            2.0 * e + e * e
        } else {
            2.0 * e
        };
        assert_eq!(got, want);
        assert_eq!(norm(&[3.0, 4.0]), 5.0);
    }
}
