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
// No workgroup memory or barriers except in matmul_tiled: those are costly on lavapipe. There every
// storage-buffer load, uniform or not, is a loop over the SIMD lanes with a bounds check per lane,
// and a vec4 load costs about what a scalar one does, so these kernels maximise FMAs per load.
struct Params {
    // flags: bit 0 accumulate into c, bit 1 add bias, bit 2 ReLU the result, bit 3 zero it where
    // the mask (bound as bias, [m, n] at bias_off) is not > 0; 2 and 3 come without split or acc;
    // bit 4 (matmul_tiled, unsplit): also c[sums_off + i] (+)= sum over k of op(a)[i, k].
    m: u32, n: u32, k: u32, flags: u32,
    a_off: u32, b_off: u32, c_off: u32, bias_off: u32,
    rsa: u32, csa: u32, rsb: u32, csb: u32,    // element (i, kk) of op(a) is a[a_off + i*rsa + kk*csa]
    kc: u32, sums_off: u32, _p1: u32, _p2: u32,     // k per split
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;
// The same buffers as a and b, read four floats at a time (the vec kernels need 4-aligned views).
@group(0) @binding(5) var<storage, read> a4: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read> b4: array<vec4<f32>>;

// TILE (the output tile side of matmul_reg and matmul_tiled) and BK (the k step matmul_tiled
// stages) are constants the host (gpu/linear.rs) puts before this source.

// Stores 4 columns col0 + step*j of one row of slab z.
fn store4(z: u32, row: u32, col0: u32, step: u32, v: vec4<f32>) {
    if (row >= p.m) { return; }
    let base = p.c_off + z * p.m * p.n + row * p.n;
    for (var j = 0u; j < 4u; j++) {
        let col = col0 + step * j;
        if (col < p.n) {
            var x = v[j];
            if ((p.flags & 2u) != 0u && z == 0u) { x += bias[p.bias_off + col]; }
            if ((p.flags & 1u) != 0u) { x += c[base + col]; }
            // The same selects as relu.wgsl, so fused and separate agree bit for bit.
            if ((p.flags & 4u) != 0u) { x = select(x, 0.0, x < 0.0); }
            if ((p.flags & 8u) != 0u) { x = select(0.0, x, bias[p.bias_off + row * p.n + col] > 0.0); }
            c[base + col] = x;
        }
    }
}

fn k_range(z: u32) -> vec2<u32> {
    let k0 = z * p.kc;
    return vec2<u32>(k0, min(p.k, k0 + p.kc));
}

@compute @workgroup_size(16, 16)
fn matmul_reg(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let row0 = wg.y * TILE + lid.y;
    let col0 = wg.x * TILE + lid.x;
    let kr = k_range(wg.z);
    // Rows and columns past the edge read a clamped (valid) address and are never stored, which keeps
    // the inner loop free of branches.
    let r0 = p.a_off + min(row0, p.m - 1u) * p.rsa;
    let r1 = p.a_off + min(row0 + 16u, p.m - 1u) * p.rsa;
    let r2 = p.a_off + min(row0 + 32u, p.m - 1u) * p.rsa;
    let r3 = p.a_off + min(row0 + 48u, p.m - 1u) * p.rsa;
    let c0 = p.b_off + min(col0, p.n - 1u) * p.csb;
    let c1 = p.b_off + min(col0 + 16u, p.n - 1u) * p.csb;
    let c2 = p.b_off + min(col0 + 32u, p.n - 1u) * p.csb;
    let c3 = p.b_off + min(col0 + 48u, p.n - 1u) * p.csb;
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
    store4(wg.z, row0, col0, 16u, acc0);
    store4(wg.z, row0 + 16u, col0, 16u, acc1);
    store4(wg.z, row0 + 32u, col0, 16u, acc2);
    store4(wg.z, row0 + 48u, col0, 16u, acc3);
}

@compute @workgroup_size(64)
fn matmul_rows(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let row0 = wg.y * 8u;
    let col0 = wg.x * 256u + lid.x;
    let kr = k_range(wg.z);
    var ra: array<u32, 8>;
    for (var i = 0u; i < 8u; i++) {
        ra[i] = p.a_off + min(row0 + i, p.m - 1u) * p.rsa;
    }
    let c0 = p.b_off + min(col0, p.n - 1u) * p.csb;
    let c1 = p.b_off + min(col0 + 64u, p.n - 1u) * p.csb;
    let c2 = p.b_off + min(col0 + 128u, p.n - 1u) * p.csb;
    let c3 = p.b_off + min(col0 + 192u, p.n - 1u) * p.csb;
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
        store4(wg.z, row0 + i, col0, 64u, acc[i]);
    }
}

var<workgroup> sa: array<f32, BK * TILE>;   // [BK][TILE], k-major
var<workgroup> sb: array<f32, BK * TILE>;   // [BK][TILE]

@compute @workgroup_size(16, 16)
fn matmul_tiled(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
                @builtin(local_invocation_index) li: u32) {
    let row_base = wg.y * TILE;
    let col_base = wg.x * TILE;
    let kr = k_range(wg.z);
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    // Row sums of op(a): the first column of workgroups, its first lane per row group.
    let sums = (p.flags & 16u) != 0u && wg.x == 0u && lid.x == 0u;
    var rs = vec4<f32>(0.0);
    for (var k0 = kr.x; k0 < kr.y; k0 += BK) {
        // 256 invocations stage 1024 values of each operand: 4 apiece, zero past the edges.
        for (var e = 0u; e < 4u; e++) {
            let idx = li + 256u * e;
            let t = idx / TILE;     // k within the step
            let u = idx % TILE;     // row (for a) or column (for b) within the tile
            let kk = k0 + t;
            let row = row_base + u;
            let col = col_base + u;
            var av = 0.0;
            if (kk < kr.y && row < p.m) { av = a[p.a_off + row * p.rsa + kk * p.csa]; }
            var bv = 0.0;
            if (kk < kr.y && col < p.n) { bv = b[p.b_off + kk * p.rsb + col * p.csb]; }
            sa[idx] = av;
            sb[idx] = bv;
        }
        workgroupBarrier();
        if (sums) {
            for (var t = 0u; t < BK; t++) {
                rs += vec4<f32>(sa[t * TILE + lid.y], sa[t * TILE + lid.y + 16u],
                                sa[t * TILE + lid.y + 32u], sa[t * TILE + lid.y + 48u]);
            }
        }
        for (var t = 0u; t < BK; t++) {
            let bv = vec4<f32>(sb[t * TILE + lid.x], sb[t * TILE + lid.x + 16u],
                               sb[t * TILE + lid.x + 32u], sb[t * TILE + lid.x + 48u]);
            acc0 = fma(vec4<f32>(sa[t * TILE + lid.y]), bv, acc0);
            acc1 = fma(vec4<f32>(sa[t * TILE + lid.y + 16u]), bv, acc1);
            acc2 = fma(vec4<f32>(sa[t * TILE + lid.y + 32u]), bv, acc2);
            acc3 = fma(vec4<f32>(sa[t * TILE + lid.y + 48u]), bv, acc3);
        }
        workgroupBarrier();
    }
    let row0 = row_base + lid.y;
    let col0 = col_base + lid.x;
    store4(wg.z, row0, col0, 16u, acc0);
    store4(wg.z, row0 + 16u, col0, 16u, acc1);
    store4(wg.z, row0 + 32u, col0, 16u, acc2);
    store4(wg.z, row0 + 48u, col0, 16u, acc3);
    if (sums) {
        for (var j = 0u; j < 4u; j++) {
            let row = row0 + 16u * j;
            if (row < p.m) {
                var v = rs[j];
                if ((p.flags & 1u) != 0u) { v += c[p.sums_off + row]; }
                c[p.sums_off + row] = v;
            }
        }
    }
}

@compute @workgroup_size(64)
fn matmul_vec_nn(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let row0 = wg.y * 8u;
    let col0 = wg.x * 256u + lid.x * 4u;
    let kr = k_range(wg.z);
    // m is a multiple of 4, so a clamped block of 4 rows stays inside the row.
    var ao0 = (p.a_off + min(row0, p.m - 4u) + kr.x * p.csa) / 4u;
    var ao1 = (p.a_off + min(row0 + 4u, p.m - 4u) + kr.x * p.csa) / 4u;
    let astep = p.csa / 4u;
    var bo = (p.b_off + min(col0, p.n - 4u) + kr.x * p.rsb) / 4u;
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
        store4(wg.z, row0 + i, col0, 1u, acc[i]);
    }
}
