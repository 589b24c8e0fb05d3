//! The CPU backend: every op in plain Rust. The kernels are free functions generic over `Scalar`
//! (f32 for the backend, f64 for finite-difference tests); `CpuBackend` runs them at once on its
//! buffers.
pub mod conv;
mod dot;
pub mod linear;
pub mod loss;
pub mod nn;
pub mod optim;
pub mod reduce;
pub mod rl;

use super::{Backend, Buf, DType, View};
use crate::{Error, Result};

/// A strided matrix operand of [`Scalar::gemm`]: element (i, j) at `ptr + i rs + j cs`.
#[derive(Clone, Copy, Debug)]
pub struct Strided<P> {
    pub ptr: P,
    pub rs: isize,
    pub cs: isize,
}

/// The element types the CPU kernels run in.
pub trait Scalar:
    num_traits::Float
    + num_traits::FromPrimitive
    + std::iter::Sum
    + Send
    + Sync
    + std::fmt::Debug
    + 'static
{
    /// `c = alpha * a b + beta * c` on strided matrices, on the calling thread (the `gemm` crate,
    /// AVX-512 where the CPU has it; its lane-summing kernels' products summed in their AVX-512
    /// order on any CPU, `dot.rs`). Callers split work across cores themselves: they know the
    /// shapes, and a fixed split keeps results independent of timing. `beta == 0` ignores `c`.
    /// # Safety
    /// The pointers and strides must describe valid `m x k`, `k x n` and `m x n` matrices, `c` not
    /// overlapping `a` or `b`.
    unsafe fn gemm(
        (m, k, n): (usize, usize, usize),
        alpha: Self,
        a: Strided<*const Self>,
        b: Strided<*const Self>,
        beta: Self,
        c: Strided<*mut Self>,
    ) {
        let p = dot::Product {
            shape: (m, k, n),
            alpha,
            a,
            b,
            beta,
            c,
        };
        if dot::lane_free(p) {
            return;
        }
        let (
            Strided {
                ptr: a,
                rs: rsa,
                cs: csa,
            },
            Strided {
                ptr: b,
                rs: rsb,
                cs: csb,
            },
        ) = (a, b);
        let Strided {
            ptr: c,
            rs: rsc,
            cs: csc,
        } = c;
        // The crate cuts the depth into blocks sized from the L1 cache and its kernel's tile, and
        // each output's sum rounds with that cut: its AVX2 kernel takes 1024 deep on a 48 KiB
        // L1, where every other kernel and cache take 512 (docs/reproducibility.md). So the depth
        // is cut here as the crate cuts it at 512, and each call stays within one of its blocks.
        // Its matrix-vector kernels (a side of 1) do not block the depth: they get it whole.
        // (Its dot-product ones never get here: `dot::lane_free` took those products.)
        let blocks = if m <= 1 || n <= 1 {
            vec![k]
        } else {
            depth_blocks(m, n, k)
        };
        let mut k0 = 0;
        for kb in blocks {
            // The crate's convention is `dst = alpha dst + beta lhs rhs`, hence the swap; blocks
            // after the first add to what the ones before left.
            gemm::gemm(
                m,
                n,
                kb,
                c,
                csc,
                rsc,
                k0 > 0 || beta != Self::zero(),
                a.offset(k0 as isize * csa),
                csa,
                rsa,
                b.offset(k0 as isize * rsb),
                csb,
                rsb,
                if k0 > 0 { Self::one() } else { beta },
                alpha,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
            k0 += kb;
        }
    }
    fn lit(x: f64) -> Self {
        Self::from_f64(x).unwrap()
    }
}

/// The depths the `gemm` crate (0.19) blocks a product of depth `k` into with a 512 cap: from the
/// start in blocks of 512 when m and n are both at most 64, else `ceil(k / 512)` equal blocks.
pub fn depth_blocks(m: usize, n: usize, k: usize) -> Vec<usize> {
    const KC: usize = 512;
    if k <= KC {
        return vec![k];
    }
    if m <= 64 && n <= 64 {
        let mut v = vec![KC; k / KC];
        if !k.is_multiple_of(KC) {
            v.push(k % KC);
        }
        return v;
    }
    let per = k.div_ceil(k.div_ceil(KC));
    let mut v = vec![per; k / per];
    if !k.is_multiple_of(per) {
        v.push(k % per);
    }
    v
}

// The `gemm` crate takes exactly these two (it panics on other types).
impl Scalar for f32 {}
impl Scalar for f64 {}

/// The cores the kernels split their work over (rayon's pool, whose threads persist, so the GEMM's
/// thread-local packing buffers stay warm across calls).
pub(crate) fn threads() -> usize {
    rayon::current_num_threads()
}

/// `f(first, run)` on one contiguous run of `len`-element units of `data` per core (`first` is the
/// index of the run's first unit).
pub(crate) fn par_runs<T: Send>(data: &mut [T], len: usize, f: impl Fn(usize, &mut [T]) + Sync) {
    use rayon::prelude::*;
    let count = data.len() / len.max(1);
    let per = count.div_ceil(threads().clamp(1, count.max(1))).max(1);
    data.par_chunks_mut(per * len.max(1))
        .enumerate()
        .for_each(|(r, run)| f(r * per, run));
}

enum Storage {
    F32(Vec<f32>),
    U32(Vec<u32>),
    /// Taken by an op as an output while it runs.
    Taken,
}

/// Runs every op at once on host memory, in f32.
#[derive(Default)]
pub struct CpuBackend {
    bufs: Vec<Storage>,
    /// Bytes written and read through the Backend calls (as a device would move them).
    up: u64,
    down: u64,
    /// Bytes of all buffers allocated (`allocated_bytes`).
    allocated: u64,
}

impl CpuBackend {
    pub fn new() -> Self {
        Self::default()
    }

    /// How many buffers have been allocated (tests check that layers allocate only at construction).
    pub fn buffer_count(&self) -> usize {
        self.bufs.len()
    }

    /// An input view as a slice. Fails if the buffer is an output of the same op: inputs and outputs
    /// of one op never share a buffer (the GPU forbids it within a dispatch too).
    pub(crate) fn f(&self, v: View) -> Result<&[f32]> {
        match &self.bufs[v.buf.id as usize] {
            Storage::F32(d) => Ok(&d[v.off..v.off + v.len]),
            Storage::U32(_) => Err(Error::Shape {
                op: "cpu",
                msg: "a u32 buffer where f32 was expected".into(),
            }),
            Storage::Taken => Err(aliasing()),
        }
    }

    pub(crate) fn u(&self, v: View) -> Result<&[u32]> {
        match &self.bufs[v.buf.id as usize] {
            Storage::U32(d) => Ok(&d[v.off..v.off + v.len]),
            Storage::F32(_) => Err(Error::Shape {
                op: "cpu",
                msg: "an f32 buffer where u32 was expected".into(),
            }),
            Storage::Taken => Err(aliasing()),
        }
    }

    /// Takes an output buffer for the duration of an op; give it back with `put`.
    pub(crate) fn take(&mut self, b: Buf) -> Result<Vec<f32>> {
        match std::mem::replace(&mut self.bufs[b.id as usize], Storage::Taken) {
            Storage::F32(d) => Ok(d),
            Storage::U32(d) => {
                self.bufs[b.id as usize] = Storage::U32(d);
                Err(Error::Shape {
                    op: "cpu",
                    msg: "a u32 buffer as an f32 output".into(),
                })
            }
            Storage::Taken => Err(aliasing()),
        }
    }

    pub(crate) fn put(&mut self, b: Buf, d: Vec<f32>) {
        self.bufs[b.id as usize] = Storage::F32(d);
    }

    /// Runs `k` with `out` taken as a mutable slice and the backend readable for inputs.
    pub(crate) fn with_out(
        &mut self,
        out: View,
        k: impl FnOnce(&Self, &mut [f32]) -> Result<()>,
    ) -> Result<()> {
        let mut d = self.take(out.buf)?;
        let r = k(self, &mut d[out.off..out.off + out.len]);
        self.put(out.buf, d);
        r
    }
}

impl CpuBackend {
    /// `with_out` for several outputs, some possibly ranges of one buffer: each buffer is taken once
    /// and cut into the (disjoint) output slices.
    pub(crate) fn with_outs<const N: usize>(
        &mut self,
        outs: [View; N],
        k: impl FnOnce(&Self, [&mut [f32]; N]) -> Result<()>,
    ) -> Result<()> {
        let mut taken: Vec<(Buf, Vec<f32>)> = Vec::new();
        for v in &outs {
            if taken.iter().all(|(b, _)| *b != v.buf) {
                match self.take(v.buf) {
                    Ok(d) => taken.push((v.buf, d)),
                    Err(e) => {
                        for (b, d) in taken {
                            self.put(b, d);
                        }
                        return Err(e);
                    }
                }
            }
        }
        let r = (|| {
            let mut slots: [Option<&mut [f32]>; N] = std::array::from_fn(|_| None);
            for (b, d) in taken.iter_mut() {
                let mut idx: Vec<usize> = (0..N).filter(|&i| outs[i].buf == *b).collect();
                idx.sort_by_key(|&i| outs[i].off);
                let mut rest: &mut [f32] = d.as_mut_slice();
                let mut pos = 0;
                for i in idx {
                    let v = outs[i];
                    if v.len == 0 {
                        slots[i] = Some(&mut []);
                        continue;
                    }
                    if v.off < pos {
                        return Err(Error::Shape {
                            op: "cpu",
                            msg: "two outputs of an op overlap".into(),
                        });
                    }
                    let tail = std::mem::take(&mut rest).split_at_mut(v.off - pos).1;
                    let (mine, tail) = tail.split_at_mut(v.len);
                    slots[i] = Some(mine);
                    rest = tail;
                    pos = v.off + v.len;
                }
            }
            k(
                self,
                slots.map(|s| s.expect("every output is in a taken buffer")),
            )
        })();
        for (b, d) in taken {
            self.put(b, d);
        }
        r
    }
}

fn aliasing() -> Error {
    Error::Shape {
        op: "cpu",
        msg: "an op's input shares a buffer with its output".into(),
    }
}

/// `y = x` or `y += x`, the `acc` convention of every gradient op.
pub fn store<T: Scalar>(dst: &mut T, v: T, acc: bool) {
    if acc {
        *dst = *dst + v;
    } else {
        *dst = v;
    }
}

impl CpuBackend {
    /// An op's own u32 output (no host traffic).
    pub(crate) fn store_u32(&mut self, dst: View, data: &[u32]) -> Result<()> {
        super::check_len("write_u32", "data", dst, data.len())?;
        match &mut self.bufs[dst.buf.id as usize] {
            Storage::U32(d) => {
                d[dst.off..dst.off + dst.len].copy_from_slice(data);
                Ok(())
            }
            _ => Err(Error::Shape {
                op: "write_u32",
                msg: "not a u32 buffer".into(),
            }),
        }
    }
}

impl Backend for CpuBackend {
    fn describe(&self) -> String {
        "cpu".into()
    }

    fn alloc(&mut self, len: usize, dtype: DType) -> Result<Buf> {
        let id = self.bufs.len() as u32;
        self.allocated += 4 * len as u64;
        self.bufs.push(match dtype {
            DType::F32 => Storage::F32(vec![0.0; len]),
            DType::U32 => Storage::U32(vec![0; len]),
        });
        Ok(Buf { id, len, dtype })
    }

    fn traffic(&self) -> (u64, u64) {
        (self.up, self.down)
    }

    fn allocated_bytes(&self) -> u64 {
        self.allocated
    }

    fn write(&mut self, dst: View, data: &[f32]) -> Result<()> {
        super::check_len("write", "data", dst, data.len())?;
        self.up += 4 * data.len() as u64;
        self.with_out(dst, |_, o| {
            o.copy_from_slice(data);
            Ok(())
        })
    }

    fn write_u32(&mut self, dst: View, data: &[u32]) -> Result<()> {
        self.up += 4 * data.len() as u64;
        self.store_u32(dst, data)
    }

    fn read(&mut self, src: View) -> Result<Vec<f32>> {
        self.down += 4 * src.len as u64;
        Ok(self.f(src)?.to_vec())
    }

    fn read_u32(&mut self, src: View) -> Result<Vec<u32>> {
        self.down += 4 * src.len as u64;
        Ok(self.u(src)?.to_vec())
    }

    fn fill(&mut self, dst: View, value: f32) -> Result<()> {
        self.with_out(dst, |_, o| {
            o.fill(value);
            Ok(())
        })
    }

    fn sync(&mut self) -> Result<()> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::depth_blocks;

    #[test]
    fn depth_blocks_cut_as_the_gemm_crate_does_at_512() {
        assert_eq!(depth_blocks(128, 50, 512), vec![512]);
        assert_eq!(depth_blocks(8, 8, 100), vec![100]);
        // Both sides at most 64: blocks of 512 from the start.
        assert_eq!(depth_blocks(32, 64, 1100), vec![512, 512, 76]);
        assert_eq!(depth_blocks(32, 64, 2048), vec![512; 4]);
        // Otherwise ceil(k / 512) blocks of ceil(k / that), the rest last: the encoder fc's
        // 20000 deep in 8 parts of 2512 is 5 blocks of 503 and one of 500.
        assert_eq!(depth_blocks(128, 128, 1100), vec![367, 367, 366]);
        assert_eq!(depth_blocks(128, 50, 2512), vec![503, 503, 503, 503, 500]);
        for (m, n, k) in [(65, 1, 5000), (3, 200, 513), (128, 50, 20000)] {
            let b = depth_blocks(m, n, k);
            assert_eq!(b.iter().sum::<usize>(), k);
            assert!(b.iter().all(|&x| x > 0 && x <= 512), "{b:?}");
        }
    }
}
