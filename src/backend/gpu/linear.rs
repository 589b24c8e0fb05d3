//! matmul on the GPU (shaders/matmul.wgsl).
use super::registry::Kernel;
use super::{GpuBackend, Tuning};
use crate::backend::{Axes, Buf, Epilogue, LinearOps, Matmul, MatmulShape, ReduceOps, View};
use crate::Result;

uniform! {
    struct Params for "matmul" {
        m: u32,
        n: u32,
        k: u32,
        flags: u32,
        a_off: u32,
        b_off: u32,
        c_off: u32,
        bias_off: u32,
        rsa: u32,
        csa: u32,
        rsb: u32,
        csb: u32,
        kc: u32,
        sums_off: u32,
        nsplit: u32,
        a_tw: u32,
        b_tw: u32,
        c_tw: u32,
        bias_tw: u32,
        sums_tw: u32,
    }
}

/// A matmul's dispatch, before it runs (see `GpuBackend::plan`).
struct Plan {
    params: Params,
    /// What binds as a and b (swapped for a transposed problem).
    ab: [Buf; 2],
    groups: (u32, u32),
    splits: usize,
    bias_buf: Buf,
    /// What binds as the bias: the bias or the ReLU mask.
    bias: Option<View>,
    /// Row sums the kernel writes.
    sums: Option<View>,
    later_sums: Option<View>,
}

/// Whether two views share elements.
fn overlap(x: View, y: View) -> bool {
    x.buf == y.buf && x.off < y.off + y.len && y.off < x.off + x.len
}

/// Which matmul kernel an adapter runs; see shaders/matmul.wgsl.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MatmulKernel {
    Reg,
    Rows,
    VecNN,
    Tiled,
    /// The GEMM of the gemm kernel set (docs/kernels.md).
    Gemm,
    /// The gemm set's kernel for outputs at most [`GEMV_MAX_N`] wide (or, transposed, tall), k spread over
    /// lanes, never split.
    Gemv,
}

/// The widest (tallest) output matmul_gemv takes.
pub const GEMV_MAX_N: usize = 64;

/// Whether matmul_gemv can take the shape, and then whether as its transpose.
fn gemv_fits(s: MatmulShape) -> Option<bool> {
    if s.n <= GEMV_MAX_N {
        Some(false)
    } else if s.m <= GEMV_MAX_N {
        Some(true)
    } else {
        None
    }
}

impl std::str::FromStr for MatmulKernel {
    type Err = crate::Error;
    /// `PCR_MATMUL`'s names.
    fn from_str(s: &str) -> crate::Result<Self> {
        match s {
            "reg" => Ok(MatmulKernel::Reg),
            "rows" => Ok(MatmulKernel::Rows),
            "vec" => Ok(MatmulKernel::VecNN),
            "tiled" => Ok(MatmulKernel::Tiled),
            "gemm" => Ok(MatmulKernel::Gemm),
            "gemv" => Ok(MatmulKernel::Gemv),
            _ => Err(crate::Error::Config(format!(
                "PCR_MATMUL={s}: expected reg, rows, vec, tiled, gemm or gemv (or unset it)"
            ))),
        }
    }
}

impl MatmulKernel {
    pub fn entry(self) -> Kernel {
        match self {
            MatmulKernel::Reg => Kernel::MatmulReg,
            MatmulKernel::Rows => Kernel::MatmulRows,
            MatmulKernel::VecNN => Kernel::MatmulVecNn,
            MatmulKernel::Tiled => Kernel::MatmulTiled,
            MatmulKernel::Gemm => Kernel::MatmulGemm,
            MatmulKernel::Gemv => Kernel::MatmulGemv,
        }
    }

    /// Workgroups along n and m.
    fn grid(self, s: MatmulShape) -> (usize, usize) {
        match self {
            MatmulKernel::Rows | MatmulKernel::VecNN => (s.n.div_ceil(256), s.m.div_ceil(8)),
            MatmulKernel::Reg | MatmulKernel::Tiled | MatmulKernel::Gemm => {
                (s.n.div_ceil(TILE), s.m.div_ceil(TILE))
            }
            MatmulKernel::Gemv => match gemv_fits(s) {
                Some(true) => (1, s.n.div_ceil(4)),
                _ => (1, s.m.div_ceil(4)),
            },
        }
    }
}

/// Output tile side of the reg, tiled and gemm kernels, the k step the tiled ones stage per
/// round, and the reg and tiled kernels' workgroup side: given to matmul.wgsl as the constants
/// TILE, BK and TILE_WG.
const TILE: usize = 64;
const BK: usize = 16;
/// Each invocation of matmul_reg and matmul_tiled owns 4 x 4 of the tile (4 vec4 accumulators,
/// unrolled), its rows and columns TILE_WG apart.
const TILE_WG: usize = TILE / 4;
// What the unrolled code still assumes: reg and tiled, the 4 x 4 per invocation and equal
// staging shares; matmul_gemm, its 128 lanes of 4 x 8 and its staging items, 64 x 16 exactly.
const _: () = assert!(TILE == 4 * TILE_WG && (BK * TILE).is_multiple_of(TILE_WG * TILE_WG));
const _: () = assert!(TILE == 64 && BK == 16);

/// Whether `kernel` can take the problem: matmul_vec_nn needs 4-aligned views, m and n,
/// matmul_gemv an output at most [`GEMV_MAX_N`] wide or tall. Ok(true): gemv runs it transposed.
fn kernel_fits(kernel: MatmulKernel, a: View, b: View, s: MatmulShape) -> Result<bool> {
    crate::error::ensure(
        "matmul",
        kernel != MatmulKernel::VecNN || vec_nn_ok(a, b, s),
        || format!("{kernel:?} needs 4-aligned views, m and n for {s:?}"),
    )?;
    crate::error::ensure(
        "matmul",
        kernel != MatmulKernel::Gemv || gemv_fits(s).is_some(),
        || format!("{kernel:?} takes outputs at most {GEMV_MAX_N} wide or tall, not {s:?}"),
    )?;
    Ok(kernel == MatmulKernel::Gemv && gemv_fits(s) == Some(true))
}

/// matmul_gemm's vec4 bits: an operand whose view and stride across its contiguous dimension
/// are 4-aligned (the contiguous one is the kernel's test: k when csa (rsb) is 1).
fn vec4_flags(a: View, b: View, (rsa, csa): (usize, usize), (rsb, csb): (usize, usize)) -> u32 {
    let across = |contig_k: bool, along_mn: usize, along_k: usize| {
        if contig_k {
            along_mn
        } else {
            along_k
        }
    };
    let mut flags = 0;
    if a.off.is_multiple_of(4) && across(csa == 1, rsa, csa).is_multiple_of(4) {
        flags |= flag::A_VEC4;
    }
    if b.off.is_multiple_of(4) && across(rsb == 1, csb, rsb).is_multiple_of(4) {
        flags |= flag::B_VEC4;
    }
    flags
}

/// The accumulate, bias and epilogue bits, and what binds as the bias: the mask takes the bias's
/// binding (a masked matmul has no bias).
fn epilogue_flags(
    epilogue: Epilogue,
    bias: Option<View>,
    acc: bool,
    fused_sums: bool,
) -> (u32, Option<View>) {
    let mut flags = 0;
    if acc {
        flags |= flag::ACC;
    }
    if bias.is_some() {
        flags |= flag::BIAS;
    }
    match epilogue {
        Epilogue::None | Epilogue::RowSums(_) if fused_sums => (flags | flag::ROW_SUMS, bias),
        Epilogue::None | Epilogue::RowSums(_) => (flags, bias),
        Epilogue::Relu => (flags | flag::RELU, bias),
        Epilogue::ReluMask(mask) => (flags | flag::RELU_MASK, Some(mask)),
    }
}

/// The bits of matmul.wgsl's `flags`, given to it by these names (`FLAG_ACC`, ...).
mod flag {
    /// Accumulate into c.
    pub const ACC: u32 = 1;
    /// Add the bias.
    pub const BIAS: u32 = 1 << 1;
    /// ReLU the result.
    pub const RELU: u32 = 1 << 2;
    /// Zero the result where the mask (bound as the bias) is not > 0.
    pub const RELU_MASK: u32 = 1 << 3;
    /// Also write the row sums of op(a) (the tiled kernels, unsplit).
    pub const ROW_SUMS: u32 = 1 << 4;
    /// matmul_gemm: operand a (b) and its stride across the contiguous dimension are 4-aligned.
    pub const A_VEC4: u32 = 1 << 5;
    pub const B_VEC4: u32 = 1 << 6;
    /// matmul_gemv: the problem is the transpose, c stored transposed.
    pub const TRANSPOSED: u32 = 1 << 7;
}

/// The constants matmul.wgsl is built with.
pub(super) const SHADER_CONSTS: &[(&str, u32)] = &[
    ("TILE", TILE as u32),
    ("BK", BK as u32),
    ("TILE_WG", TILE_WG as u32),
    ("FLAG_ACC", flag::ACC),
    ("FLAG_BIAS", flag::BIAS),
    ("FLAG_RELU", flag::RELU),
    ("FLAG_RELU_MASK", flag::RELU_MASK),
    ("FLAG_ROW_SUMS", flag::ROW_SUMS),
    ("FLAG_A_VEC4", flag::A_VEC4),
    ("FLAG_B_VEC4", flag::B_VEC4),
    ("FLAG_TRANSPOSED", flag::TRANSPOSED),
];

impl GpuBackend {
    /// Workgroup memory pays on real GPUs and costs on lavapipe. There, the weight gradient
    /// (a transposed) takes the vec4 kernel where aligned, and wide outputs the row kernel (the
    /// fastest there at batch 128: `pcr-gpu bench ops --filter linear`). `PCR_MATMUL=reg|rows|vec|tiled` (read when
    /// the backend opens) overrides where the kernel applies.
    pub fn matmul_kernel(&self, a: View, b: View, s: MatmulShape) -> MatmulKernel {
        match self.matmul_forced {
            Some(MatmulKernel::VecNN) if !vec_nn_ok(a, b, s) => {}
            Some(MatmulKernel::Gemv) if gemv_fits(s).is_none() => {}
            Some(k) => return k,
            None => {}
        }
        if self.gpu_kernels() {
            MatmulKernel::Gemm
        } else if self.tuning() == Tuning::Gpu {
            MatmulKernel::Tiled
        } else if vec_nn_ok(a, b, s) {
            MatmulKernel::VecNN
        } else if s.n >= 128 {
            MatmulKernel::Rows
        } else {
            MatmulKernel::Reg
        }
    }

    /// The kernel `matmul` runs for `p`: [`GpuBackend::matmul_kernel`]'s, with the gemm set's GEMM giving
    /// way to matmul_gemv for an output at most 64 wide (or tall) that it would not split, unless
    /// the row sums beside it (which the GEMM takes in its pass: the weight gradients) would cost
    /// a dispatch of their own.
    pub fn kernel_for(&self, p: &Matmul) -> MatmulKernel {
        let k = self.matmul_kernel(p.a, p.b, p.shape);
        let s = p.shape;
        let tiles = s.n.div_ceil(TILE) * s.m.div_ceil(TILE);
        // matmul_gemv puts 4 rows a workgroup on one grid axis: past 4 x 65535 rows (or the
        // adapter's limit) the GEMM, with 64 a workgroup, takes the shape.
        let (gx, gy) = MatmulKernel::Gemv.grid(s);
        let grid_ok = gx.max(gy) <= self.limits.max_compute_workgroups_per_dimension as usize;
        let narrow = gemv_fits(s).is_some()
            && grid_ok
            && gemm_k_splits(tiles, s.k, self.split_min_k) == 1
            && !matches!(p.epilogue, Epilogue::RowSums(_));
        if k == MatmulKernel::Gemm && self.matmul_forced.is_none() && narrow {
            MatmulKernel::Gemv
        } else {
            k
        }
    }

    /// `matmul` with an explicit kernel choice (tests run every kernel).
    pub fn matmul_with(&mut self, kernel: MatmulKernel, p: Matmul) -> Result<()> {
        let Some(mut plan) = self.plan(kernel, p)? else {
            return Ok(());
        };
        let s = p.shape;
        // Split partials go to scratch slabs and are added into c by a tree reduction afterwards.
        let out = if plan.splits > 1 {
            plan.params.c_off = 0;
            self.scratch(plan.splits * s.m * s.n)?
        } else {
            p.c.buf
        };
        self.launch(kernel, &plan, out, plan.splits as u32)?;
        if plan.splits > 1 {
            let parts = out.slice(0, plan.splits * s.m * s.n);
            let axes = Axes {
                outer: plan.splits,
                mid: s.m * s.n,
                inner: 1,
            };
            self.sum_axes(parts, p.c, axes, 1.0, p.acc)?;
        }
        self.later_sums(&p, &plan)
    }

    /// Dispatches `plan`'s kernel with `out` bound as c and `z` workgroups along z (splits, or
    /// twins).
    fn launch(&mut self, kernel: MatmulKernel, plan: &Plan, out: Buf, z: u32) -> Result<()> {
        let [a, b] = plan.ab;
        self.dispatch(
            kernel.entry(),
            bytemuck::bytes_of(&plan.params),
            &[a, b, plan.bias_buf, out, a, b],
            [plan.groups.0, plan.groups.1, z],
        )
    }

    /// The row sums the kernel did not take (the direct set's kernels, split matmuls), by `sum_axes`.
    fn later_sums(&mut self, p: &Matmul, plan: &Plan) -> Result<()> {
        match plan.later_sums {
            Some(sums) => self.sum_axes(p.a, sums, p.row_sum_axes(), 1.0, p.acc),
            None => Ok(()),
        }
    }

    /// The K-splits of a matmul over `tiles` output tiles, and the k each split takes.
    fn k_plan(&self, kernel: MatmulKernel, ep: Epilogue, tiles: usize, k: usize) -> (usize, usize) {
        let gemm = kernel == MatmulKernel::Gemm;
        // A ReLU needs the whole sum, so a matmul with one is never split (the Mlp layers that
        // have one are k <= 1024: the direct set never splits them, the gemm set would).
        let splits = match ep {
            Epilogue::Relu | Epilogue::ReluMask(_) => 1,
            _ if kernel == MatmulKernel::Gemv => 1,
            _ if gemm => gemm_k_splits(tiles, k, self.split_min_k),
            _ => self.k_splits(tiles, k),
        };
        // matmul_gemm's splits start on a staging step, so its vec4 reads along k stay aligned.
        let step = if gemm { BK } else { 1 };
        let kc = k.div_ceil(splits).next_multiple_of(step).max(1);
        (k.div_ceil(kc).max(1), kc)
    }

    /// The kernel's parameters for `p` (c_off as unsplit), its grid along n and m, its splits,
    /// what binds as the bias, and row sums left for `sum_axes`. None: nothing to compute.
    fn plan(&self, kernel: MatmulKernel, p: Matmul) -> Result<Option<Plan>> {
        p.check()?;
        let Matmul {
            a,
            b,
            bias,
            c,
            shape: s,
            acc,
            epilogue,
        } = p;
        let transposed = kernel_fits(kernel, a, b, s)?;
        if s.m == 0 || s.n == 0 {
            return Ok(None);
        }
        let (mut rsa, csa) = if s.trans_a { (1, s.m) } else { (s.k, 1) };
        let (rsb, mut csb) = if s.trans_b { (1, s.k) } else { (s.n, 1) };
        let (gx, gy) = kernel.grid(s);
        let gemm = kernel == MatmulKernel::Gemm;
        let (splits, kc) = self.k_plan(kernel, epilogue, gx * gy, s.k);
        let mut flags = 0;
        if gemm {
            // A single row (column) is never offset by its stride: zero it, so the stride does not
            // stop the vec4 reads along k.
            if s.m == 1 {
                rsa = 0;
            }
            if s.n == 1 {
                csb = 0;
            }
            flags |= vec4_flags(a, b, (rsa, csa), (rsb, csb));
        }
        // The tiled kernels sum the rows of a as they stage them, into c's buffer, when they run
        // unsplit; otherwise sum_axes does, after.
        let (fused_sums, later_sums) = match epilogue {
            Epilogue::RowSums(v)
                if matches!(kernel, MatmulKernel::Tiled | MatmulKernel::Gemm)
                    && splits == 1
                    && v.buf == c.buf =>
            {
                (Some(v), None)
            }
            Epilogue::RowSums(v) => (None, Some(v)),
            _ => (None, None),
        };
        // Split partials carry no acc: the reduction adds into c.
        let (ep, bias) = epilogue_flags(epilogue, bias, splits == 1 && acc, fused_sums.is_some());
        let flags = flags | ep;
        // The transposed problem c^T = op(b)^T op(a)^T: b's view as the kernel's a, a's as its b
        // (bound so too), c stored transposed.
        let ((mut am, mut an), mut ab, mut flags) = ((s.m, s.n), [a.buf, b.buf], flags);
        let ((mut a_off, mut rsa, mut csa), (mut b_off, mut rsb, mut csb)) =
            ((a.off, rsa, csa), (b.off, rsb, csb));
        if transposed {
            (am, an, ab, flags) = (s.n, s.m, [b.buf, a.buf], flags | flag::TRANSPOSED);
            ((a_off, rsa, csa), (b_off, rsb, csb)) = ((b.off, csb, rsb), (a.off, csa, rsa));
        }
        let params = Params {
            m: am as u32,
            n: an as u32,
            k: s.k as u32,
            flags,
            a_off: a_off as u32,
            b_off: b_off as u32,
            c_off: c.off as u32,
            bias_off: bias.map_or(0, |v| v.off as u32),
            rsa: rsa as u32,
            csa: csa as u32,
            rsb: rsb as u32,
            csb: csb as u32,
            kc: kc as u32,
            sums_off: fused_sums.map_or(0, |v| v.off as u32),
            nsplit: splits as u32,
            a_tw: 0,
            b_tw: 0,
            c_tw: 0,
            bias_tw: 0,
            sums_tw: 0,
        };
        Ok(Some(Plan {
            params,
            ab,
            groups: (gx as u32, gy as u32),
            splits,
            bias_buf: bias.map_or(a.buf, |v| v.buf),
            bias,
            sums: fused_sums,
            later_sums,
        }))
    }

    /// Two matmuls as one dispatch (z = twin) when they are one problem at two offsets: the same
    /// kernel, shape, flags and buffers, unsplit, with no output of one overlapping anything of the
    /// other (row sums left to `sum_axes` included). Else false, and nothing ran.
    fn matmul_twins(&mut self, p: [Matmul; 2]) -> Result<bool> {
        let kernel = self.kernel_for(&p[0]);
        if kernel != self.kernel_for(&p[1]) {
            return Ok(false);
        }
        let (Some(x), Some(y)) = (self.plan(kernel, p[0])?, self.plan(kernel, p[1])?) else {
            return Ok(false);
        };
        let (q0, q1) = (p[0], p[1]);
        let same_bufs = q0.a.buf == q1.a.buf
            && q0.b.buf == q1.b.buf
            && q0.c.buf == q1.c.buf
            && x.bias.map(|v| v.buf) == y.bias.map(|v| v.buf)
            && x.sums.map(|v| v.buf) == y.sums.map(|v| v.buf);
        let alike = q0.shape == q1.shape
            && x.splits == 1
            && y.splits == 1
            && x.params.flags == y.params.flags
            && (
                x.params.rsa,
                x.params.csa,
                x.params.rsb,
                x.params.csb,
                x.params.kc,
            ) == (
                y.params.rsa,
                y.params.csa,
                y.params.rsb,
                y.params.csb,
                y.params.kc,
            );
        // Twin 1 at or after twin 0 in every buffer, by whole elements.
        let apart = |a: u32, b: u32| b.checked_sub(a);
        let strides = (
            apart(x.params.a_off, y.params.a_off),
            apart(x.params.b_off, y.params.b_off),
            apart(x.params.c_off, y.params.c_off),
            apart(x.params.bias_off, y.params.bias_off),
            apart(x.params.sums_off, y.params.sums_off),
        );
        let (Some(a_tw), Some(b_tw), Some(c_tw), Some(bias_tw), Some(sums_tw)) = strides else {
            return Ok(false);
        };
        // Outputs (c, row sums) against everything of the other twin, and each other.
        let outs = |q: &Matmul, pl: &Plan| [Some(q.c), pl.sums, pl.later_sums];
        let all = |q: &Matmul, pl: &Plan| {
            [
                Some(q.a),
                Some(q.b),
                pl.bias,
                Some(q.c),
                pl.sums,
                pl.later_sums,
            ]
        };
        let clash = |o: &[Option<View>], v: &[Option<View>]| {
            o.iter()
                .flatten()
                .any(|o| v.iter().flatten().any(|v| overlap(*o, *v)))
        };
        if !(same_bufs && alike)
            || clash(&outs(&q0, &x), &all(&q1, &y))
            || clash(&outs(&q1, &y), &all(&q0, &x))
        {
            return Ok(false);
        }
        let both = Plan {
            params: Params {
                a_tw,
                b_tw,
                c_tw,
                bias_tw,
                sums_tw,
                ..x.params
            },
            ..x
        };
        self.launch(kernel, &both, q0.c.buf, 2)?;
        // Row sums the kernel does not take follow, one per twin.
        self.later_sums(&q0, &both)?;
        self.later_sums(&q1, &y)?;
        Ok(true)
    }

    /// How many K-slices to cut a matmul into so that `tiles` output tiles still fill the device:
    /// a few workgroups per thread on lavapipe, a few hundred on a GPU. Long K only.
    pub fn k_splits(&self, tiles: usize, k: usize) -> usize {
        let want = match self.tuning() {
            Tuning::Software => 8,
            Tuning::Gpu => 512,
        };
        if tiles >= want || k < 2048 {
            1
        } else {
            (want / tiles).min(k / 512).clamp(1, 64)
        }
    }
}

/// The compute units the gemm set's split policy aims to fill twice over: an H100's 132 SMs (wgpu does not
/// report a device's count; fewer units only make the splits finer than they need be).
pub const GEMM_UNITS: usize = 132;

/// The shortest k the gemm set splits by default. Each split costs a reduction dispatch; below 2048 (the
/// heads and the first layers' input gradients, k = 1024; the weight gradients, k = batch) the
/// estimated gain on an H100 is under 1% of an update against about 25 more dispatches a pcr
/// update, so these wait for a measurement (`PCR_SPLIT_MIN_K=256`, in scripts/device-check.sh).
pub const GEMM_SPLIT_MIN_K: usize = 2048;

/// The gemm set's K-splits: when k >= `min_k` and the output tiles are fewer than 2 x [`GEMM_UNITS`], as many
/// splits as keep the tiles x splits within that, each at least 128 deep, at most 64.
pub fn gemm_k_splits(tiles: usize, k: usize, min_k: usize) -> usize {
    let want = 2 * GEMM_UNITS;
    if tiles >= want || k < min_k.max(256) {
        1
    } else {
        (want / tiles).min(k / 128).clamp(1, 64)
    }
}

/// matmul_vec_nn reads b (not transposed) and a (transposed, stored [k, m]) as vec4 rows.
pub fn vec_nn_ok(a: View, b: View, s: MatmulShape) -> bool {
    s.trans_a && !s.trans_b && [a.off, b.off, s.m, s.n].iter().all(|x| x.is_multiple_of(4))
}

impl LinearOps for GpuBackend {
    fn matmul(&mut self, p: Matmul) -> Result<()> {
        self.matmul_with(self.kernel_for(&p), p)
    }

    fn matmul_pair(&mut self, p: [Matmul; 2]) -> Result<()> {
        if !self.matmul_twins(p)? {
            self.matmul(p[0])?;
            self.matmul(p[1])?;
        }
        Ok(())
    }
}
