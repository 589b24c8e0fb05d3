// matmul: c[m, n] (+)= op(a) op(b) (+ bias[n]) on strided row/column views, so one kernel serves
// x W^T (forward), dY W (input gradient) and dY^T X (weight gradient).
//
// Split-K: workgroup z sums k in [z*kc, min(k, (z+1)*kc)) and writes its partial to the z-th
// [m, n] slab of c; the host then adds the slabs with reduce::sum_axes (a tree, so no atomics).
// Without a split, kc = k and there is one slab. Bias goes into slab 0 only.
//
// Variants, chosen by adapter type and shape on the host:
//   matmul_reg   64x64 tile per workgroup, 4x4 per invocation, operands straight from storage.
//   matmul_rows  8 rows of c per workgroup, 4 columns per invocation 64 apart.
//   matmul_vec_nn a transposed (stored [k, m]) and b not: per k, one vec4 of b (4 columns) and two
//                vec4s of a (8 rows) feed 8 vec4 FMAs. Needs 4-aligned views, m and n.
//   matmul_tiled the 64x64 tile staged through workgroup memory in K-steps of 16, for real GPUs.
//   matmul_gemm  the gemm set's GEMM for real GPUs (below, and docs/kernels.md).
// No workgroup memory or barriers except in matmul_tiled: those are costly on lavapipe. There every
// storage-buffer load, uniform or not, is a loop over the SIMD lanes with a bounds check per lane,
// and a vec4 load costs about what a scalar one does, so these kernels maximise FMAs per load.
struct Params {
    // flags, the FLAG_* bits of src/backend/gpu/linear.rs: FLAG_ACC accumulate into c, FLAG_BIAS
    // add bias, FLAG_RELU ReLU the result, FLAG_RELU_MASK zero it where the mask (bound as bias,
    // [m, n] at bias_off) is not > 0 (the last two without split or acc); FLAG_ROW_SUMS (tiled
    // kernels, unsplit): also c[sums_off + i] (+)= sum over k of op(a)[i, k].
    m: u32, n: u32, k: u32, flags: u32,
    a_off: u32, b_off: u32, c_off: u32, bias_off: u32,
    rsa: u32, csa: u32, rsb: u32, csb: u32,    // element (i, kk) of op(a) is a[a_off + i*rsa + kk*csa]
    kc: u32, sums_off: u32, nsplit: u32, a_tw: u32,  // kc: k per split; nsplit: splits per twin
    b_tw: u32, c_tw: u32, bias_tw: u32, sums_tw: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;
// The same buffers as a and b, read four floats at a time (the vec kernels need 4-aligned views).
@group(0) @binding(5) var<storage, read> a4: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read> b4: array<vec4<f32>>;

// TILE (the output tile side of matmul_reg and matmul_tiled), BK (the k step matmul_tiled
// stages) and TILE_WG (their workgroup side, TILE / 4: each invocation owns rows and columns
// TILE_WG apart, 4 of each) are constants the host (gpu/linear.rs) puts before this source.

// Stores 4 columns col0 + step*j of one row of slab z. Flags bit 7: the kernel computes the
// transposed problem (c^T = op(b)^T op(a)^T, for a c at most 64 rows tall), so its (row, col) is
// c's (col, row), and the bias goes by its row.
fn store4(z: u32, row: u32, col0: u32, step: u32, v: vec4<f32>) {
    if (row >= p.m) { return; }
    let tr = (p.flags & FLAG_TRANSPOSED) != 0u;
    let base = c_base + z * p.m * p.n;
    for (var j = 0u; j < 4u; j++) {
        let col = col0 + step * j;
        if (col < p.n) {
            let at = select(row * p.n + col, col * p.m + row, tr);
            var x = v[j];
            if ((p.flags & FLAG_BIAS) != 0u && z == 0u) { x += bias[bias_base + select(col, row, tr)]; }
            if ((p.flags & FLAG_ACC) != 0u) { x += c[base + at]; }
            // The same selects as relu.wgsl, so fused and separate agree bit for bit.
            if ((p.flags & FLAG_RELU) != 0u) { x = select(x, 0.0, x < 0.0); }
            if ((p.flags & FLAG_RELU_MASK) != 0u) { x = select(0.0, x, bias[bias_base + at] > 0.0); }
            c[base + at] = x;
        }
    }
}

// Twins (LinearOps::matmul_pair, the two Q heads): workgroup z = twin * nsplit + split, and twin 1's
// operands, output, bias (or mask) and row sums lie a fixed stride (a_tw, ...) after twin 0's.
// These are the current workgroup's bases; `start` sets them and returns the split.
var<private> a_base: u32;
var<private> b_base: u32;
var<private> c_base: u32;
var<private> bias_base: u32;
var<private> sums_base: u32;

fn start(wz: u32) -> u32 {
    let t = wz / p.nsplit;
    a_base = p.a_off + t * p.a_tw;
    b_base = p.b_off + t * p.b_tw;
    c_base = p.c_off + t * p.c_tw;
    bias_base = p.bias_off + t * p.bias_tw;
    sums_base = p.sums_off + t * p.sums_tw;
    return wz - t * p.nsplit;
}

fn k_range(z: u32) -> vec2<u32> {
    let k0 = z * p.kc;
    return vec2<u32>(k0, min(p.k, k0 + p.kc));
}

@compute @workgroup_size(TILE_WG, TILE_WG)
fn matmul_reg(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let row0 = wg.y * TILE + lid.y;
    let col0 = wg.x * TILE + lid.x;
    let z = start(wg.z);
    let kr = k_range(z);
    // Rows and columns past the edge read a clamped (valid) address and are never stored, which keeps
    // the inner loop free of branches.
    let r0 = a_base + min(row0, p.m - 1u) * p.rsa;
    let r1 = a_base + min(row0 + TILE_WG, p.m - 1u) * p.rsa;
    let r2 = a_base + min(row0 + 2u * TILE_WG, p.m - 1u) * p.rsa;
    let r3 = a_base + min(row0 + 3u * TILE_WG, p.m - 1u) * p.rsa;
    let c0 = b_base + min(col0, p.n - 1u) * p.csb;
    let c1 = b_base + min(col0 + TILE_WG, p.n - 1u) * p.csb;
    let c2 = b_base + min(col0 + 2u * TILE_WG, p.n - 1u) * p.csb;
    let c3 = b_base + min(col0 + 3u * TILE_WG, p.n - 1u) * p.csb;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    var ao = kr.x * p.csa;
    var bo = kr.x * p.rsb;
    for (var kk = kr.x; kk < kr.y; kk++) {
        let bv = vec4<f32>(b[c0 + bo], b[c1 + bo], b[c2 + bo], b[c3 + bo]);
        acc0 = fma(vec4<f32>(a[r0 + ao]), bv, acc0);
        acc1 = fma(vec4<f32>(a[r1 + ao]), bv, acc1);
        acc2 = fma(vec4<f32>(a[r2 + ao]), bv, acc2);
        acc3 = fma(vec4<f32>(a[r3 + ao]), bv, acc3);
        ao += p.csa;
        bo += p.rsb;
    }
    store4(z, row0, col0, TILE_WG, acc0);
    store4(z, row0 + TILE_WG, col0, TILE_WG, acc1);
    store4(z, row0 + 2u * TILE_WG, col0, TILE_WG, acc2);
    store4(z, row0 + 3u * TILE_WG, col0, TILE_WG, acc3);
}

@compute @workgroup_size(64)
fn matmul_rows(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let row0 = wg.y * 8u;
    let col0 = wg.x * 256u + lid.x;
    let z = start(wg.z);
    let kr = k_range(z);
    var ra: array<u32, 8>;
    for (var i = 0u; i < 8u; i++) {
        ra[i] = a_base + min(row0 + i, p.m - 1u) * p.rsa;
    }
    let c0 = b_base + min(col0, p.n - 1u) * p.csb;
    let c1 = b_base + min(col0 + 64u, p.n - 1u) * p.csb;
    let c2 = b_base + min(col0 + 128u, p.n - 1u) * p.csb;
    let c3 = b_base + min(col0 + 192u, p.n - 1u) * p.csb;
    var acc: array<vec4<f32>, 8>;
    for (var i = 0u; i < 8u; i++) { acc[i] = vec4<f32>(0.0); }
    var ao = kr.x * p.csa;
    var bo = kr.x * p.rsb;
    for (var kk = kr.x; kk < kr.y; kk++) {
        let bv = vec4<f32>(b[c0 + bo], b[c1 + bo], b[c2 + bo], b[c3 + bo]);
        acc[0] = fma(vec4<f32>(a[ra[0] + ao]), bv, acc[0]);
        acc[1] = fma(vec4<f32>(a[ra[1] + ao]), bv, acc[1]);
        acc[2] = fma(vec4<f32>(a[ra[2] + ao]), bv, acc[2]);
        acc[3] = fma(vec4<f32>(a[ra[3] + ao]), bv, acc[3]);
        acc[4] = fma(vec4<f32>(a[ra[4] + ao]), bv, acc[4]);
        acc[5] = fma(vec4<f32>(a[ra[5] + ao]), bv, acc[5]);
        acc[6] = fma(vec4<f32>(a[ra[6] + ao]), bv, acc[6]);
        acc[7] = fma(vec4<f32>(a[ra[7] + ao]), bv, acc[7]);
        ao += p.csa;
        bo += p.rsb;
    }
    for (var i = 0u; i < 8u; i++) {
        store4(z, row0 + i, col0, 64u, acc[i]);
    }
}

var<workgroup> sa: array<f32, BK * TILE>;   // [BK][TILE], k-major
var<workgroup> sb: array<f32, BK * TILE>;   // [BK][TILE]

@compute @workgroup_size(TILE_WG, TILE_WG)
fn matmul_tiled(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
                @builtin(local_invocation_index) li: u32) {
    let row_base = wg.y * TILE;
    let col_base = wg.x * TILE;
    let z = start(wg.z);
    let kr = k_range(z);
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    // Row sums of op(a): the first column of workgroups, its first lane per row group.
    let sums = (p.flags & FLAG_ROW_SUMS) != 0u && wg.x == 0u && lid.x == 0u;
    var rs = vec4<f32>(0.0);
    for (var k0 = kr.x; k0 < kr.y; k0 += BK) {
        // The TILE_WG^2 invocations stage the BK x TILE values of each operand, an equal share
        // apiece (4 at 64 x 16), zero past the edges.
        for (var e = 0u; e < BK * TILE / (TILE_WG * TILE_WG); e++) {
            let idx = li + TILE_WG * TILE_WG * e;
            let t = idx / TILE;     // k within the step
            let u = idx % TILE;     // row (for a) or column (for b) within the tile
            let kk = k0 + t;
            let row = row_base + u;
            let col = col_base + u;
            var av = 0.0;
            if (kk < kr.y && row < p.m) { av = a[a_base + row * p.rsa + kk * p.csa]; }
            var bv = 0.0;
            if (kk < kr.y && col < p.n) { bv = b[b_base + kk * p.rsb + col * p.csb]; }
            sa[idx] = av;
            sb[idx] = bv;
        }
        workgroupBarrier();
        if (sums) {
            for (var t = 0u; t < BK; t++) {
                rs += vec4<f32>(sa[t * TILE + lid.y], sa[t * TILE + lid.y + TILE_WG],
                                sa[t * TILE + lid.y + 2u * TILE_WG],
                                sa[t * TILE + lid.y + 3u * TILE_WG]);
            }
        }
        for (var t = 0u; t < BK; t++) {
            let bv = vec4<f32>(sb[t * TILE + lid.x], sb[t * TILE + lid.x + TILE_WG],
                               sb[t * TILE + lid.x + 2u * TILE_WG],
                               sb[t * TILE + lid.x + 3u * TILE_WG]);
            acc0 = fma(vec4<f32>(sa[t * TILE + lid.y]), bv, acc0);
            acc1 = fma(vec4<f32>(sa[t * TILE + lid.y + TILE_WG]), bv, acc1);
            acc2 = fma(vec4<f32>(sa[t * TILE + lid.y + 2u * TILE_WG]), bv, acc2);
            acc3 = fma(vec4<f32>(sa[t * TILE + lid.y + 3u * TILE_WG]), bv, acc3);
        }
        workgroupBarrier();
    }
    let row0 = row_base + lid.y;
    let col0 = col_base + lid.x;
    store4(z, row0, col0, TILE_WG, acc0);
    store4(z, row0 + TILE_WG, col0, TILE_WG, acc1);
    store4(z, row0 + 2u * TILE_WG, col0, TILE_WG, acc2);
    store4(z, row0 + 3u * TILE_WG, col0, TILE_WG, acc3);
    if (sums) {
        for (var j = 0u; j < 4u; j++) {
            let row = row0 + TILE_WG * j;
            if (row < p.m) {
                var v = rs[j];
                if ((p.flags & FLAG_ACC) != 0u) { v += c[sums_base + row]; }
                c[sums_base + row] = v;
            }
        }
    }
}

@compute @workgroup_size(64)
fn matmul_vec_nn(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let row0 = wg.y * 8u;
    let col0 = wg.x * 256u + lid.x * 4u;
    let z = start(wg.z);
    let kr = k_range(z);
    // m is a multiple of 4, so a clamped block of 4 rows stays inside the row.
    var ao0 = (a_base + min(row0, p.m - 4u) + kr.x * p.csa) / 4u;
    var ao1 = (a_base + min(row0 + 4u, p.m - 4u) + kr.x * p.csa) / 4u;
    let astep = p.csa / 4u;
    var bo = (b_base + min(col0, p.n - 4u) + kr.x * p.rsb) / 4u;
    let bstep = p.rsb / 4u;
    var acc: array<vec4<f32>, 8>;
    for (var i = 0u; i < 8u; i++) { acc[i] = vec4<f32>(0.0); }
    for (var kk = kr.x; kk < kr.y; kk++) {
        let bv = b4[bo];
        let a0 = a4[ao0];
        let a1 = a4[ao1];
        acc[0] = fma(vec4<f32>(a0.x), bv, acc[0]);
        acc[1] = fma(vec4<f32>(a0.y), bv, acc[1]);
        acc[2] = fma(vec4<f32>(a0.z), bv, acc[2]);
        acc[3] = fma(vec4<f32>(a0.w), bv, acc[3]);
        acc[4] = fma(vec4<f32>(a1.x), bv, acc[4]);
        acc[5] = fma(vec4<f32>(a1.y), bv, acc[5]);
        acc[6] = fma(vec4<f32>(a1.z), bv, acc[6]);
        acc[7] = fma(vec4<f32>(a1.w), bv, acc[7]);
        ao0 += astep;
        ao1 += astep;
        bo += bstep;
    }
    for (var i = 0u; i < 8u; i++) {
        store4(z, row0 + i, col0, 1u, acc[i]);
    }
}

// ---- matmul_gemm: the GPU-shaped GEMM (kernel set gemm) ----
// A 64 x 64 tile of c per workgroup of 128 invocations; invocation (tx, ty) = (li % 8, li / 8) owns
// the contiguous 4 x 8 block at rows 4ty.., columns 8tx.. . Each k step (BK) stages both operands
// into workgroup memory as [k][row or column], vec4-packed, so the inner loop reads one vec4 of a
// and two of b for 32 FMAs. Staging puts consecutive invocations along whichever of an operand's
// dimensions is contiguous in memory (k for x and weights read as W^T, rows or columns for dY^T
// and X in the weight gradient), so a warp's loads coalesce, and reads vec4s where the view and
// stride are 4-aligned (FLAG_A_VEC4 and FLAG_B_VEC4, set by the host). Two staging buffers: step s + 1's
// global loads are in flight while step s computes, one barrier a step. kc (the k of one split)
// is a multiple of BK, so every split starts 4-aligned.
var<workgroup> ga: array<vec4<f32>, 2u * BK * TILE / 4u>;   // [buffer][k][row / 4]
var<workgroup> gb: array<vec4<f32>, 2u * BK * TILE / 4u>;   // [buffer][k][column / 4]

// One operand as staging sees it: element (r, kk), r a row of op(a) or a column of op(b), lies at
// off + r * s_r + kk * s_k, for r < extent; `vec`: its 4-aligned vec4 reads are allowed.
struct Operand { which: u32, off: u32, s_r: u32, s_k: u32, extent: u32, vec: bool }

fn operand(which: u32) -> Operand {
    if (which == 0u) {
        return Operand(0u, a_base, p.rsa, p.csa, p.m, (p.flags & FLAG_A_VEC4) != 0u);
    }
    return Operand(1u, b_base, p.csb, p.rsb, p.n, (p.flags & FLAG_B_VEC4) != 0u);
}

fn load(o: Operand, r: u32, kk: u32, kend: u32) -> f32 {
    if (r >= o.extent || kk >= kend) { return 0.0; }
    let i = o.off + r * o.s_r + kk * o.s_k;
    if (o.which == 0u) { return a[i]; }
    return b[i];
}

fn load4(o: Operand, i: u32) -> vec4<f32> {
    if (o.which == 0u) { return a4[i / 4u]; }
    return b4[i / 4u];
}

// Staging item e (0 or 1) of invocation li for the step at k0 of the tile starting at r0: 4
// consecutive values along the operand's contiguous dimension. With them, their place: (k of the
// first, row) when the four run along k, else (k, vec4 slot of 4 rows).
struct Item { v: vec4<f32>, t: u32, q: u32 }

fn item(o: Operand, li: u32, e: u32, r0: u32, k0: u32, kend: u32) -> Item {
    let v = li + 128u * e;
    if (o.s_k == 1u) {
        // Along k: 4 values of row q at k0 + 4 * (v % 4).
        let q = v / 4u;
        let t = 4u * (v % 4u);
        let r = r0 + q;
        let kk = k0 + t;
        if (o.vec && r < o.extent && kk + 3u < kend) {
            return Item(load4(o, o.off + r * o.s_r + kk), t, q);
        }
        return Item(vec4<f32>(load(o, r, kk, kend), load(o, r, kk + 1u, kend),
                              load(o, r, kk + 2u, kend), load(o, r, kk + 3u, kend)), t, q);
    }
    // Along rows: rows 4 * (v % 16).. at k0 + v / 16.
    let t = v / 16u;
    let q = v % 16u;
    let r = r0 + 4u * q;
    let kk = k0 + t;
    if (o.vec && r + 3u < o.extent && kk < kend) {
        return Item(load4(o, o.off + r + kk * o.s_k), t, q);
    }
    return Item(vec4<f32>(load(o, r, kk, kend), load(o, r + 1u, kk, kend),
                          load(o, r + 2u, kk, kend), load(o, r + 3u, kk, kend)), t, q);
}

// Writes an item into staging buffer `buf` ([k][TILE / 4] vec4s) of its operand: whole when it
// runs along rows, one component into each of 4 k rows when it runs along k.
fn put(o: Operand, buf: u32, it: Item) {
    let base = buf * BK * (TILE / 4u);
    if (o.s_k != 1u) {
        let at = base + it.t * (TILE / 4u) + it.q;
        if (o.which == 0u) { ga[at] = it.v; } else { gb[at] = it.v; }
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        let at = base + (it.t + j) * (TILE / 4u) + it.q / 4u;
        if (o.which == 0u) { ga[at][it.q % 4u] = it.v[j]; } else { gb[at][it.q % 4u] = it.v[j]; }
    }
}

@compute @workgroup_size(128)
fn matmul_gemm(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let row_base = wg.y * TILE;
    let col_base = wg.x * TILE;
    let tx = li % 8u;
    let ty = li / 8u;
    let z = start(wg.z);
    let kr = k_range(z);
    // Rows 4ty..4ty+3 (one vec4 each): columns 8tx..8tx+3 in c?0, 8tx+4.. in c?1.
    var c00 = vec4<f32>(0.0); var c01 = vec4<f32>(0.0);
    var c10 = vec4<f32>(0.0); var c11 = vec4<f32>(0.0);
    var c20 = vec4<f32>(0.0); var c21 = vec4<f32>(0.0);
    var c30 = vec4<f32>(0.0); var c31 = vec4<f32>(0.0);
    // Row sums of op(a) (FLAG_ROW_SUMS): the first column of workgroups, the lanes with tx = 0.
    let sums = (p.flags & FLAG_ROW_SUMS) != 0u && wg.x == 0u && tx == 0u;
    var rs = vec4<f32>(0.0);
    var cur = 0u;
    let oa = operand(0u);
    let ob = operand(1u);
    if (kr.x < kr.y) {
        put(oa, 0u, item(oa, li, 0u, row_base, kr.x, kr.y));
        put(oa, 0u, item(oa, li, 1u, row_base, kr.x, kr.y));
        put(ob, 0u, item(ob, li, 0u, col_base, kr.x, kr.y));
        put(ob, 0u, item(ob, li, 1u, col_base, kr.x, kr.y));
    }
    workgroupBarrier();
    for (var k0 = kr.x; k0 < kr.y; k0 += BK) {
        let next = k0 + BK < kr.y;
        var na0: Item; var na1: Item; var nb0: Item; var nb1: Item;
        if (next) {
            na0 = item(oa, li, 0u, row_base, k0 + BK, kr.y);
            na1 = item(oa, li, 1u, row_base, k0 + BK, kr.y);
            nb0 = item(ob, li, 0u, col_base, k0 + BK, kr.y);
            nb1 = item(ob, li, 1u, col_base, k0 + BK, kr.y);
        }
        let base = cur * BK * (TILE / 4u);
        for (var t = 0u; t < BK; t++) {
            let s = base + t * (TILE / 4u);
            let av = ga[s + ty];
            let b0 = gb[s + 2u * tx];
            let b1 = gb[s + 2u * tx + 1u];
            c00 = fma(vec4<f32>(av.x), b0, c00); c01 = fma(vec4<f32>(av.x), b1, c01);
            c10 = fma(vec4<f32>(av.y), b0, c10); c11 = fma(vec4<f32>(av.y), b1, c11);
            c20 = fma(vec4<f32>(av.z), b0, c20); c21 = fma(vec4<f32>(av.z), b1, c21);
            c30 = fma(vec4<f32>(av.w), b0, c30); c31 = fma(vec4<f32>(av.w), b1, c31);
            if (sums) { rs += av; }
        }
        if (next) {
            put(oa, 1u - cur, na0);
            put(oa, 1u - cur, na1);
            put(ob, 1u - cur, nb0);
            put(ob, 1u - cur, nb1);
        }
        workgroupBarrier();
        cur = 1u - cur;
    }
    let row = row_base + 4u * ty;
    let col = col_base + 8u * tx;
    store4(z, row, col, 1u, c00); store4(z, row, col + 4u, 1u, c01);
    store4(z, row + 1u, col, 1u, c10); store4(z, row + 1u, col + 4u, 1u, c11);
    store4(z, row + 2u, col, 1u, c20); store4(z, row + 2u, col + 4u, 1u, c21);
    store4(z, row + 3u, col, 1u, c30); store4(z, row + 3u, col + 4u, 1u, c31);
    if (sums) {
        for (var j = 0u; j < 4u; j++) {
            if (row + j < p.m) {
                var v = rs[j];
                if ((p.flags & FLAG_ACC) != 0u) { v += c[sums_base + row + j]; }
                c[sums_base + row + j] = v;
            }
        }
    }
}

// ---- matmul_gemv: the gemm set's kernel for narrow outputs (n <= 64, or m <= 64 transposed; unsplit) ----
// The heads (n = 1, 12, 50) and the first layers' input gradients leave most of a 64 x 64 tile
// idle and run few workgroups; here a workgroup of 256 owns 4 rows of c by all n columns and
// spreads k over 16 lanes instead. Lane (g, kl) = (li / 16, li % 16) sums columns 4g..4g+3 of the
// 4 rows over kk = kl, kl + 16, ...; the 16 partial sums of each (row, column group) are then added
// in a fixed order through workgroup memory, so the result has the same bits every run.
var<workgroup> gv: array<vec4<f32>, 1024u>;   // [row][column group][k lane]

@compute @workgroup_size(256)
fn matmul_gemv(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let z = start(wg.z);
    let g = li / 16u;
    let kl = li % 16u;
    let row0 = wg.y * 4u;
    let oa = operand(0u);
    let ob = operand(1u);
    // Rows and columns past the edge read a clamped (valid) address and are never stored.
    var ra: array<u32, 4>;
    for (var i = 0u; i < 4u; i++) { ra[i] = oa.off + min(row0 + i, p.m - 1u) * oa.s_r; }
    var cb: array<u32, 4>;
    for (var j = 0u; j < 4u; j++) { cb[j] = ob.off + min(4u * g + j, p.n - 1u) * ob.s_r; }
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var kk = kl; kk < p.k; kk += 16u) {
        let bk = kk * ob.s_k;
        let bv = vec4<f32>(b[cb[0] + bk], b[cb[1] + bk], b[cb[2] + bk], b[cb[3] + bk]);
        let ak = kk * oa.s_k;
        acc0 = fma(vec4<f32>(a[ra[0] + ak]), bv, acc0);
        acc1 = fma(vec4<f32>(a[ra[1] + ak]), bv, acc1);
        acc2 = fma(vec4<f32>(a[ra[2] + ak]), bv, acc2);
        acc3 = fma(vec4<f32>(a[ra[3] + ak]), bv, acc3);
    }
    gv[(0u * 16u + g) * 16u + kl] = acc0;
    gv[(1u * 16u + g) * 16u + kl] = acc1;
    gv[(2u * 16u + g) * 16u + kl] = acc2;
    gv[(3u * 16u + g) * 16u + kl] = acc3;
    workgroupBarrier();
    // Lane li < 64 adds the 16 partials of row li / 16, column group li % 16.
    if (li < 64u && 4u * (li % 16u) < p.n) {
        var v = vec4<f32>(0.0);
        for (var t = 0u; t < 16u; t++) { v += gv[li * 16u + t]; }
        store4(z, row0 + li / 16u, 4u * (li % 16u), 1u, v);
    }
}
