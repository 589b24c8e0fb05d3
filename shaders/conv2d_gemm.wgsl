// conv2d as implicit GEMMs through workgroup memory, for real GPUs (Tuning::Gpu; lavapipe keeps
// conv2d.wgsl, whose kernels suit its per-lane loads). Same layouts and Params as conv2d.wgsl: 3x3,
// stride 1 or 2, no padding, NCHW, weight [c_out, c_in, 3, 3]. No atomics: every sum has a fixed
// order, so a run gives the same bits every time.
//
// A pixel index p is flat over (sample, row, column) of the output (fwd, dw) or of the input (dx).
//   conv2d_fwd_gemm_s1/_s2 — y[co, p] = sum over k = (ci, ky, kx) of w[co, k] x[k, p], + bias, ReLU
//       when p.relu. A workgroup owns TP = 64 pixels x TC = 32 output channels; per step of
//       CI_STEP input channels it stages the im2col rows of its pixels (lane i loads pixel i, so
//       consecutive lanes read consecutive addresses) and the weights [k][co]; an invocation then
//       owns 4 pixels (16 apart, so its stores coalesce with its neighbours') x 8 channels: 32 FMAs
//       per 4 scalar and 2 vec4 workgroup loads.
//   conv2d_dx_gemm_s1      — dx[ci, p] = sum over k = (co, ky, kx) of w[co, ci, ky, kx] dy[co, p - (ky, kx)]
//       (zero outside dy), tiled as the forward with ci in place of co; zeroed where the mask in aux
//       is not > 0 when p.relu.
//   conv2d_dw_gemm_s1/_s2  — dw[co, (ci, ky, kx)] = sum over p of dy[co, p] x[(ci, ky, kx), p] and
//       db[co] = sum over p of dy[co, p], in one pass: a workgroup owns 32 output channels x DW_CI
//       input channels (x 9 taps) of one split of the pixels; per chunk of DW_PK pixels it stages
//       dy [pixel][co] and the im2col values [ci][tap][pixel]; an invocation owns 4 channels x 9
//       taps of one input channel (36 FMAs per vec4 and 9 scalar loads). Split z (of per_split
//       pixels) writes its partial [dw | db] to slab z at dst_off, for the host to add; with one
//       split the kernel writes dw at dst_off and db at db_off itself (`acc` adding).
// Bindings as conv2d.wgsl: fwd (x, w, b, y), dx (dy, w, mask or -, dx), dw (x, -, dy, out).
struct Params {
    n: u32, c_in: u32, h: u32, w: u32,
    c_out: u32, ho: u32, wo: u32, stride: u32,
    src_off: u32, wts_off: u32, aux_off: u32, dst_off: u32,
    // fwd: ReLU the output; dx: zero it where the mask (aux) is not > 0.
    acc: u32, relu: u32,
    // dw: db's offset (one split), the floats of one [dw | db] slab (0: one split), pixels per split.
    db_off: u32, slab: u32, per_split: u32, _p0: u32, _p1: u32, _p2: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> wts: array<f32>;
@group(0) @binding(3) var<storage, read> aux: array<f32>;
@group(0) @binding(4) var<storage, read_write> dst: array<f32>;

// WG, TP, TC, CI_STEP, DW_CI and DW_PK are constants the host (gpu/conv.rs) puts before this
// source; the lane layouts below assume WG = 64, TP = 64, TC = 32 and DW_CI = 8.
const KS: u32 = CI_STEP * 9u;

var<workgroup> sx: array<f32, KS * TP>;          // [k][pixel]
var<workgroup> sw: array<vec4<f32>, KS * 8u>;     // [k][channel / 4]

// Pixel q of a rows x cols grid per sample, clamped to the last: (sample, row, column).
fn pixel(q: u32, total: u32, rows: u32, cols: u32) -> vec3<u32> {
    let qc = min(q, total - 1u);
    let plane = rows * cols;
    let b = qc / plane;
    let r = qc - b * plane;
    let y = r / cols;
    return vec3<u32>(b, y, r - y * cols);
}

// The 4 pixels of lane (lx, _) of tile t, clamped: flat indices.
fn lane_pixels(t: u32, lx: u32) -> vec4<u32> {
    let b = t * TP + lx;
    return vec4<u32>(b, b + 16u, b + 32u, b + 48u);
}

// One staged step of the fwd / dx tile: lane (lx, ly)'s 4 pixels (16 apart) x 8 channels, as
// acc[2j + h] for pixel j and channels 4h..4h+3.
fn tile_step(lx: u32, ly: u32, acc: ptr<function, array<vec4<f32>, 8>>) {
    for (var k = 0u; k < KS; k++) {
        let xr = k * TP + lx;
        let x0 = sx[xr];
        let x1 = sx[xr + 16u];
        let x2 = sx[xr + 32u];
        let x3 = sx[xr + 48u];
        let wa = sw[k * 8u + ly * 2u];
        let wb = sw[k * 8u + ly * 2u + 1u];
        (*acc)[0] = fma(vec4<f32>(x0), wa, (*acc)[0]);
        (*acc)[1] = fma(vec4<f32>(x0), wb, (*acc)[1]);
        (*acc)[2] = fma(vec4<f32>(x1), wa, (*acc)[2]);
        (*acc)[3] = fma(vec4<f32>(x1), wb, (*acc)[3]);
        (*acc)[4] = fma(vec4<f32>(x2), wa, (*acc)[4]);
        (*acc)[5] = fma(vec4<f32>(x2), wb, (*acc)[5]);
        (*acc)[6] = fma(vec4<f32>(x3), wa, (*acc)[6]);
        (*acc)[7] = fma(vec4<f32>(x3), wb, (*acc)[7]);
    }
}

fn gemm_fwd(wg: vec3<u32>, li: u32, s: u32) {
    let hw = p.h * p.w;
    let hwo = p.ho * p.wo;
    let total = p.n * hwo;
    let kk = p.c_in * 9u;
    let co0 = wg.y * TC;
    // Staging: lane li loads pixel li of the tile.
    let e = pixel(wg.x * TP + li, total, p.ho, p.wo);
    let xb = p.src_off + e.x * p.c_in * hw + e.y * s * p.w + e.z * s;
    let lx = li % 16u;
    let ly = li / 16u;
    var acc: array<vec4<f32>, 8>;   // [pixel j][channels 4h..4h+3] at 2j + h
    for (var ci0 = 0u; ci0 < p.c_in; ci0 += CI_STEP) {
        for (var k = 0u; k < KS; k++) {
            let ci = ci0 + k / 9u;
            let t = k % 9u;
            let ok = ci < p.c_in;
            let v = src[xb + min(ci, p.c_in - 1u) * hw + (t / 3u) * p.w + t % 3u];
            sx[k * TP + li] = select(0.0, v, ok);
        }
        // KS x 32 weights as KS x 8 vec4, 64 lanes: channel-major loads of one k row each.
        for (var r = li; r < KS * 8u; r += WG) {
            let k = r / 8u;
            let c4 = (r % 8u) * 4u;
            let ci = ci0 + k / 9u;
            let col = ci * 9u + k % 9u;
            var v = vec4<f32>(0.0);
            if (ci < p.c_in) {
                for (var c = 0u; c < 4u; c++) {
                    let co = co0 + c4 + c;
                    if (co < p.c_out) { v[c] = wts[p.wts_off + co * kk + col]; }
                }
            }
            sw[r] = v;
        }
        workgroupBarrier();
        tile_step(lx, ly, &acc);
        workgroupBarrier();
    }
    let q = lane_pixels(wg.x, lx);
    fwd_store(q.x, total, hwo, co0 + ly * 8u, acc[0], acc[1]);
    fwd_store(q.y, total, hwo, co0 + ly * 8u, acc[2], acc[3]);
    fwd_store(q.z, total, hwo, co0 + ly * 8u, acc[4], acc[5]);
    fwd_store(q.w, total, hwo, co0 + ly * 8u, acc[6], acc[7]);
}

// y at output pixel q for the 8 channels co..co+7 that exist: + bias, ReLU if asked (the same
// select as relu.wgsl).
fn fwd_store(q: u32, total: u32, hwo: u32, co: u32, lo: vec4<f32>, hi: vec4<f32>) {
    if (q >= total) { return; }
    let b = q / hwo;
    let base = p.dst_off + b * p.c_out * hwo + (q - b * hwo);
    for (var c = 0u; c < 8u; c++) {
        let ch = co + c;
        if (ch < p.c_out) {
            var v = select(hi[c % 4u], lo[c % 4u], c < 4u);
            v += aux[p.aux_off + ch];
            if (p.relu != 0u) { v = select(v, 0.0, v < 0.0); }
            dst[base + ch * hwo] = v;
        }
    }
}

@compute @workgroup_size(WG)
fn conv2d_fwd_gemm_s1(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    gemm_fwd(wg, li, 1u);
}

@compute @workgroup_size(WG)
fn conv2d_fwd_gemm_s2(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    gemm_fwd(wg, li, 2u);
}

@compute @workgroup_size(WG)
fn conv2d_dx_gemm_s1(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let hw = p.h * p.w;
    let hwo = p.ho * p.wo;
    let total = p.n * hw;
    let ci0 = wg.y * TC;
    // Staging: lane li loads input pixel li of the tile, the dy values its taps reach.
    let e = pixel(wg.x * TP + li, total, p.h, p.w);
    let db = p.src_off + e.x * p.c_out * hwo;
    let lx = li % 16u;
    let ly = li / 16u;
    var acc: array<vec4<f32>, 8>;
    for (var co0 = 0u; co0 < p.c_out; co0 += CI_STEP) {
        for (var k = 0u; k < KS; k++) {
            let co = co0 + k / 9u;
            let t = k % 9u;
            let oy = i32(e.y) - i32(t / 3u);
            let ox = i32(e.z) - i32(t % 3u);
            let ok = co < p.c_out && oy >= 0 && ox >= 0 && oy < i32(p.ho) && ox < i32(p.wo);
            let o = db + min(co, p.c_out - 1u) * hwo + u32(clamp(oy, 0, i32(p.ho) - 1)) * p.wo
                + u32(clamp(ox, 0, i32(p.wo) - 1));
            sx[k * TP + li] = select(0.0, src[o], ok);
        }
        // w[co, ci, tap] for k = (co, tap) and 32 input channels, as KS x 8 vec4.
        for (var r = li; r < KS * 8u; r += WG) {
            let k = r / 8u;
            let c4 = (r % 8u) * 4u;
            let co = co0 + k / 9u;
            let t = k % 9u;
            var v = vec4<f32>(0.0);
            if (co < p.c_out) {
                for (var c = 0u; c < 4u; c++) {
                    let ci = ci0 + c4 + c;
                    if (ci < p.c_in) { v[c] = wts[p.wts_off + (co * p.c_in + ci) * 9u + t]; }
                }
            }
            sw[r] = v;
        }
        workgroupBarrier();
        tile_step(lx, ly, &acc);
        workgroupBarrier();
    }
    let q = lane_pixels(wg.x, lx);
    dx_store(q.x, total, hw, ci0 + ly * 8u, acc[0], acc[1]);
    dx_store(q.y, total, hw, ci0 + ly * 8u, acc[2], acc[3]);
    dx_store(q.z, total, hw, ci0 + ly * 8u, acc[4], acc[5]);
    dx_store(q.w, total, hw, ci0 + ly * 8u, acc[6], acc[7]);
}

// dx at input pixel q for the 8 channels ci..ci+7 that exist, overwritten; zeroed where the mask
// (aux, dx's shape) is not > 0 when p.relu (the same select as relu.wgsl's backward).
fn dx_store(q: u32, total: u32, hw: u32, ci: u32, lo: vec4<f32>, hi: vec4<f32>) {
    if (q >= total) { return; }
    let b = q / hw;
    let rel = b * p.c_in * hw + (q - b * hw);
    for (var c = 0u; c < 8u; c++) {
        let ch = ci + c;
        if (ch < p.c_in) {
            var v = select(hi[c % 4u], lo[c % 4u], c < 4u);
            let i = rel + ch * hw;
            if (p.relu != 0u) { v = select(0.0, v, aux[p.aux_off + i] > 0.0); }
            dst[p.dst_off + i] = v;
        }
    }
}

var<workgroup> gy: array<vec4<f32>, DW_PK * 8u>;        // dy [pixel][channel / 4]
var<workgroup> gx: array<f32, DW_CI * 9u * DW_PK>;      // x [ci][tap][pixel]

fn gemm_dw(wg: vec3<u32>, li: u32, s: u32) {
    let hw = p.h * p.w;
    let hwo = p.ho * p.wo;
    let total = p.n * hwo;
    let ci0 = wg.x * DW_CI;
    let co0 = wg.y * TC;
    let first = wg.z * p.per_split;
    let end = min(total, first + p.per_split);
    // Compute: lane (cg, cl) owns channels co0 + 4 cg .. + 3 of input channel ci0 + cl.
    let cg = li % 8u;
    let cl = li / 8u;
    // Staging: lane li loads pixel li % DW_PK of each chunk.
    let sp = li % DW_PK;
    let sr = li / DW_PK;
    var t: array<vec4<f32>, 9>;
    var bsum = vec4<f32>(0.0);
    for (var q0 = first; q0 < end; q0 += DW_PK) {
        let q = q0 + sp;
        let live = q < end;
        let e = pixel(q, total, p.ho, p.wo);
        let yb = p.aux_off + e.x * p.c_out * hwo + e.y * p.wo + e.z;
        // 32 channels x DW_PK pixels of dy, WG / DW_PK channels per pass.
        for (var c = sr; c < TC; c += WG / DW_PK) {
            let co = co0 + c;
            let v = select(0.0, aux[yb + min(co, p.c_out - 1u) * hwo], live && co < p.c_out);
            gy[sp * 8u + c / 4u][c % 4u] = v;
        }
        let xb = p.src_off + e.x * p.c_in * hw + e.y * s * p.w + e.z * s;
        for (var r = sr; r < DW_CI * 9u; r += WG / DW_PK) {
            let ci = ci0 + r / 9u;
            let tap = r % 9u;
            let v = src[xb + min(ci, p.c_in - 1u) * hw + (tap / 3u) * p.w + tap % 3u];
            gx[r * DW_PK + sp] = select(0.0, v, live && ci < p.c_in);
        }
        workgroupBarrier();
        let xo = cl * 9u * DW_PK;
        for (var j = 0u; j < DW_PK; j++) {
            let g = gy[j * 8u + cg];
            t[0] = fma(vec4<f32>(gx[xo + j]), g, t[0]);
            t[1] = fma(vec4<f32>(gx[xo + DW_PK + j]), g, t[1]);
            t[2] = fma(vec4<f32>(gx[xo + 2u * DW_PK + j]), g, t[2]);
            t[3] = fma(vec4<f32>(gx[xo + 3u * DW_PK + j]), g, t[3]);
            t[4] = fma(vec4<f32>(gx[xo + 4u * DW_PK + j]), g, t[4]);
            t[5] = fma(vec4<f32>(gx[xo + 5u * DW_PK + j]), g, t[5]);
            t[6] = fma(vec4<f32>(gx[xo + 6u * DW_PK + j]), g, t[6]);
            t[7] = fma(vec4<f32>(gx[xo + 7u * DW_PK + j]), g, t[7]);
            t[8] = fma(vec4<f32>(gx[xo + 8u * DW_PK + j]), g, t[8]);
            bsum += g;
        }
        workgroupBarrier();
    }
    let kk = p.c_in * 9u;
    let ci = ci0 + cl;
    let split = p.slab != 0u;
    let wbase = select(p.dst_off, p.dst_off + wg.z * p.slab, split);
    let bbase = select(p.db_off, wbase + p.c_out * kk, split);
    let accum = p.acc != 0u && !split;
    for (var c = 0u; c < 4u; c++) {
        let co = co0 + cg * 4u + c;
        if (co < p.c_out && ci < p.c_in) {
            for (var tap = 0u; tap < 9u; tap++) {
                let i = wbase + co * kk + ci * 9u + tap;
                var v = t[tap][c];
                if (accum) { v += dst[i]; }
                dst[i] = v;
            }
        }
        // The bias sums: one lane per channel group, in the first input-channel block.
        if (co < p.c_out && cl == 0u && wg.x == 0u) {
            var v = bsum[c];
            if (accum) { v += dst[bbase + co]; }
            dst[bbase + co] = v;
        }
    }
}

@compute @workgroup_size(WG)
fn conv2d_dw_gemm_s1(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    gemm_dw(wg, li, 1u);
}

@compute @workgroup_size(WG)
fn conv2d_dw_gemm_s2(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    gemm_dw(wg, li, 2u);
}
