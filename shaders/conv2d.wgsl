// conv2d: 3x3, stride 1 or 2, no padding, NCHW, weight [c_out, c_in, 3, 3]. No atomics; workgroup
// memory only for conv2d_dw's final sum.
//
// The kernels are register-tiled on row segments: an invocation owns SEG consecutive pixels of one
// row, so each input row it touches is loaded once and reused by all 3 taps of every pixel (on
// lavapipe, Mesa 22.3 here, a storage load inside a loop becomes a per-lane scalar loop, so loads
// per FMA set the speed).
// Lanes differ by segment and share channels, so weight loads are uniform across a workgroup.
// Accumulators are arrays indexed only by constants once the fixed-count loops unroll (stores go
// through helpers called with constant indices for that reason); a dynamic index would demote
// them to memory.
//   conv2d_fwd_s1/_s2 — y = conv(x, w) + b, ReLU'd when p.relu, as an implicit GEMM (the im2col
//                       index is stepped through the window, never stored): a workgroup owns 64
//                       segments x 8 output channels, an invocation SEG pixels x 8 channels.
//   conv2d_dx_s1      — dx as a direct gather over dy: an invocation owns SEG dx pixels x 8 input
//                       channels; per (output channel, ky) it loads the SEG + 2 dy values its taps
//                       reach, zero outside dy.
//   conv2d_dx_s2      — dx at stride 2 (only the first layer has it, and the agent never asks for
//                       it there): 2 pixels x 8 channels per invocation, each tap tested against the
//                       stride grid.
//   conv2d_dw_s1/_s2  — dw as an implicit GEMM reduced over batch x output pixels: a workgroup owns
//                       one input channel's 9 taps x 4 output channels (of one batch split); its
//                       64 invocations stride over the segments, then 9 of them sum the 64
//                       partials in a fixed order.
// Bindings: fwd (x, w, b, y), dx (dy, w, mask or -, dx), dw (x, -, dy, dw); unused slots repeat an input.
struct Params {
    n: u32, c_in: u32, h: u32, w: u32,
    c_out: u32, ho: u32, wo: u32, stride: u32,
    src_off: u32, wts_off: u32, aux_off: u32, dst_off: u32,
    acc: u32,
    // conv2d_dw: 64 work items as (samples, rows, segments), for stepping without divisions.
    step_b: u32, step_y: u32, step_x: u32,
    // conv2d_dw: samples per batch split; split z (workgroup z) sums samples [z nb, (z + 1) nb)
    // into the z-th dw slab at dst_off (the host adds the slabs; one split writes dw itself).
    nb: u32,
    // conv2d_fwd: ReLU the output (y = max(conv + b, 0)); conv2d_dx: zero dx where aux (a mask of
    // dx's shape) is not > 0.
    relu: u32, _p1: u32, _p2: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> wts: array<f32>;
@group(0) @binding(3) var<storage, read> aux: array<f32>;
@group(0) @binding(4) var<storage, read_write> dst: array<f32>;

// SEG (pixels per row segment), WG (invocations per workgroup), CH (channels per invocation of fwd
// and dx) and DW_CH (output channels per dw workgroup) are constants the host (gpu/conv.rs) puts
// before this source when it builds the pipelines.

// Row segment g (flat over samples, rows, segments of a `rows` x `cols` grid), clamped to the last
// one: (sample, row, first column).
fn segment(g: u32, total: u32, rows: u32, cols: u32) -> vec3<u32> {
    let nseg = (cols + SEG - 1u) / SEG;
    let gc = min(g, total - 1u);
    let r = gc / nseg;
    let b = r / rows;
    return vec3<u32>(b, r - b * rows, (gc - r * nseg) * SEG);
}

// The 8 weight rows (clamped to the last channel) a tile of channels ch..ch+7 reads, `stride`
// apart, as two vec4s of base offsets.
fn weight_rows(ch: u32, count: u32, stride: u32) -> array<vec4<u32>, 2> {
    let last = count - 1u;
    let o = p.wts_off;
    return array<vec4<u32>, 2>(
        vec4<u32>(o + min(ch, last) * stride, o + min(ch + 1u, last) * stride,
                  o + min(ch + 2u, last) * stride, o + min(ch + 3u, last) * stride),
        vec4<u32>(o + min(ch + 4u, last) * stride, o + min(ch + 5u, last) * stride,
                  o + min(ch + 6u, last) * stride, o + min(ch + 7u, last) * stride));
}

fn wload(r: vec4<u32>, k: u32) -> vec4<f32> {
    return vec4<f32>(wts[r.x + k], wts[r.y + k], wts[r.z + k], wts[r.w + k]);
}

// y (or dx) at `base + c * plane` for the 4 channels ch..ch+3 that exist; `bias` from aux (and the
// ReLU if asked), or (dx) zeroed where the mask in aux is not > 0 if asked; `acc` adds to what is
// there.
fn store4(base: u32, plane: u32, ch: u32, count: u32, v: vec4<f32>, bias: bool) {
    for (var c = 0u; c < 4u; c++) {
        if (ch + c < count) {
            let i = base + c * plane;
            var x = v[c];
            if (bias) {
                x += aux[p.aux_off + ch + c];
                // The same select as relu.wgsl, so fused and separate ReLU agree bit for bit.
                if (p.relu != 0u) { x = select(x, 0.0, x < 0.0); }
            } else if (p.relu != 0u) {
                // As relu.wgsl's backward: the mask is dx's shape, at aux_off.
                x = select(0.0, x, aux[p.aux_off + i - p.dst_off] > 0.0);
            }
            if (p.acc != 0u) { x += dst[i]; }
            dst[i] = x;
        }
    }
}

fn fwd_seg(wg: vec3<u32>, li: u32, s: u32) {
    let nseg = (p.wo + SEG - 1u) / SEG;
    let total = p.n * p.ho * nseg;
    let g = wg.x * WG + li;
    let e = segment(g, total, p.ho, p.wo);
    let hw = p.h * p.w;
    let kk = p.c_in * 9u;
    var xr = p.src_off + e.x * p.c_in * hw + e.y * s * p.w;
    let c0 = e.z * s;
    let wl = p.w - 1u;
    let co = wg.y * CH;
    let wr = weight_rows(co, p.c_out, kk);
    var acc: array<vec4<f32>, 2u * SEG>;   // [pixel][channels 0-3, 4-7]
    let nx = (SEG - 1u) * s + 3u;
    var k = 0u;
    for (var ci = 0u; ci < p.c_in; ci++) {
        for (var ky = 0u; ky < 3u; ky++) {
            // Columns past the row's end are clamped: they only feed pixels that are not stored.
            var xv: array<f32, 2u * SEG + 1u>;
            for (var j = 0u; j < nx; j++) {
                xv[j] = src[xr + min(c0 + j, wl)];
            }
            for (var kx = 0u; kx < 3u; kx++) {
                let wa = wload(wr[0], k);
                let wb = wload(wr[1], k);
                for (var i = 0u; i < SEG; i++) {
                    let v = vec4<f32>(xv[i * s + kx]);
                    acc[2u * i] = fma(v, wa, acc[2u * i]);
                    acc[2u * i + 1u] = fma(v, wb, acc[2u * i + 1u]);
                }
                k += 1u;
            }
            xr += p.w;
        }
        xr += hw - 3u * p.w;
    }
    if (g >= total) { return; }
    let hwo = p.ho * p.wo;
    let base = p.dst_off + (e.x * p.c_out + co) * hwo + e.y * p.wo + e.z;
    fwd_store(base, hwo, e.z, co, acc[0], acc[1], 0u);
    fwd_store(base, hwo, e.z, co, acc[2], acc[3], 1u);
    fwd_store(base, hwo, e.z, co, acc[4], acc[5], 2u);
    fwd_store(base, hwo, e.z, co, acc[6], acc[7], 3u);
    fwd_store(base, hwo, e.z, co, acc[8], acc[9], 4u);
    fwd_store(base, hwo, e.z, co, acc[10], acc[11], 5u);
    fwd_store(base, hwo, e.z, co, acc[12], acc[13], 6u);
    fwd_store(base, hwo, e.z, co, acc[14], acc[15], 7u);
}

fn fwd_store(base: u32, hwo: u32, ox0: u32, co: u32, lo: vec4<f32>, hi: vec4<f32>, i: u32) {
    if (ox0 + i < p.wo) {
        store4(base + i, hwo, co, p.c_out, lo, true);
        store4(base + i + 4u * hwo, hwo, co + 4u, p.c_out, hi, true);
    }
}

@compute @workgroup_size(WG)
fn conv2d_fwd_s1(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    fwd_seg(wg, li, 1u);
}

@compute @workgroup_size(WG)
fn conv2d_fwd_s2(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    fwd_seg(wg, li, 2u);
}

@compute @workgroup_size(WG)
fn conv2d_dx_s1(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let nseg = (p.w + SEG - 1u) / SEG;
    let total = p.n * p.h * nseg;
    let g = wg.x * WG + li;
    let e = segment(g, total, p.h, p.w);
    let hwo = p.ho * p.wo;
    let ci = wg.y * CH;
    let wr = weight_rows(ci, p.c_in, 9u);
    let wstep = p.c_in * 9u;
    let wol = i32(p.wo) - 1;
    let hol = i32(p.ho) - 1;
    var acc: array<vec4<f32>, 2u * SEG>;
    var dr = p.src_off + e.x * p.c_out * hwo;
    var k = 0u;
    for (var co = 0u; co < p.c_out; co++) {
        for (var ky = 0u; ky < 3u; ky++) {
            let oy = i32(e.y) - i32(ky);
            let row_ok = (oy >= 0) & (oy <= hol);
            let ro = dr + u32(clamp(oy, 0, hol)) * p.wo;
            // dv[j] is dy at column ix0 - 2 + j; outside dy it reads a valid address and is zeroed.
            var dv: array<f32, SEG + 2u>;
            for (var j = 0u; j < SEG + 2u; j++) {
                let ox = i32(e.z + j) - 2;
                let ok = row_ok & (ox >= 0) & (ox <= wol);
                dv[j] = select(0.0, src[ro + u32(clamp(ox, 0, wol))], ok);
            }
            for (var kx = 0u; kx < 3u; kx++) {
                let wa = wload(wr[0], k);
                let wb = wload(wr[1], k);
                for (var i = 0u; i < SEG; i++) {
                    let v = vec4<f32>(dv[i + 2u - kx]);
                    acc[2u * i] = fma(v, wa, acc[2u * i]);
                    acc[2u * i + 1u] = fma(v, wb, acc[2u * i + 1u]);
                }
                k += 1u;
            }
        }
        dr += hwo;
        k += wstep - 9u;
    }
    if (g >= total) { return; }
    let hw = p.h * p.w;
    let base = p.dst_off + (e.x * p.c_in + ci) * hw + e.y * p.w + e.z;
    dx_store(base, hw, e.z, ci, acc[0], acc[1], 0u);
    dx_store(base, hw, e.z, ci, acc[2], acc[3], 1u);
    dx_store(base, hw, e.z, ci, acc[4], acc[5], 2u);
    dx_store(base, hw, e.z, ci, acc[6], acc[7], 3u);
    dx_store(base, hw, e.z, ci, acc[8], acc[9], 4u);
    dx_store(base, hw, e.z, ci, acc[10], acc[11], 5u);
    dx_store(base, hw, e.z, ci, acc[12], acc[13], 6u);
    dx_store(base, hw, e.z, ci, acc[14], acc[15], 7u);
}

fn dx_store(base: u32, hw: u32, ix0: u32, ci: u32, lo: vec4<f32>, hi: vec4<f32>, i: u32) {
    if (ix0 + i < p.w) {
        store4(base + i, hw, ci, p.c_in, lo, false);
        store4(base + i + 4u * hw, hw, ci + 4u, p.c_in, hi, false);
    }
}

// Input pixel q (flat over n, h, w) as (sample, row, column).
fn dx_pixel(q: u32) -> vec3<u32> {
    let hw = p.h * p.w;
    let b = q / hw;
    let r = q - b * hw;
    let iy = r / p.w;
    return vec3<u32>(b, iy, r - iy * p.w);
}

// Offset within a dy plane of the output pixel that tap (ky, kx) of input pixel (iy, ix) comes
// from (0 if none), and whether there is one: iy - ky must be on the stride grid and inside dy.
fn dx_tap(iy: u32, ix: u32, ky: u32, kx: u32) -> vec2<u32> {
    let ny = i32(iy) - i32(ky);
    let nx = i32(ix) - i32(kx);
    let sh = p.stride - 1u;
    let m = i32(sh);
    let oy = ny >> sh;
    let ox = nx >> sh;
    let ok = (ny >= 0) & (nx >= 0) & ((ny & m) == 0) & ((nx & m) == 0) & (oy < i32(p.ho))
        & (ox < i32(p.wo));
    return vec2<u32>(select(0u, u32(oy) * p.wo + u32(ox), ok), u32(ok));
}

fn dx_store_px(q: u32, ci: u32, v: vec4<f32>) {
    let hw = p.h * p.w;
    if (q >= p.n * hw) { return; }
    let b = q / hw;
    store4(p.dst_off + (b * p.c_in + ci) * hw + (q - b * hw), hw, ci, p.c_in, v, false);
}

@compute @workgroup_size(WG)
fn conv2d_dx_s2(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let hw = p.h * p.w;
    let hwo = p.ho * p.wo;
    let npx = p.n * hw;
    let q0 = wg.x * 2u * WG + li;
    let q1 = q0 + WG;
    let e0 = dx_pixel(min(q0, npx - 1u));
    let e1 = dx_pixel(min(q1, npx - 1u));
    let d0 = p.src_off + e0.x * p.c_out * hwo;
    let d1 = p.src_off + e1.x * p.c_out * hwo;
    let ci = wg.y * CH;
    let wr = weight_rows(ci, p.c_in, 9u);
    let wstep = p.c_in * 9u;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var b0 = vec4<f32>(0.0);
    var b1 = vec4<f32>(0.0);
    for (var ky = 0u; ky < 3u; ky++) {
        for (var kx = 0u; kx < 3u; kx++) {
            let t0 = dx_tap(e0.y, e0.z, ky, kx);
            let t1 = dx_tap(e1.y, e1.z, ky, kx);
            let ok0 = t0.y != 0u;
            let ok1 = t1.y != 0u;
            var g0 = d0 + t0.x;
            var g1 = d1 + t1.x;
            var k = ky * 3u + kx;
            for (var co = 0u; co < p.c_out; co++) {
                let wa = wload(wr[0], k);
                let wb = wload(wr[1], k);
                let v0 = vec4<f32>(select(0.0, src[g0], ok0));
                let v1 = vec4<f32>(select(0.0, src[g1], ok1));
                a0 = fma(v0, wa, a0);
                a1 = fma(v0, wb, a1);
                b0 = fma(v1, wa, b0);
                b1 = fma(v1, wb, b1);
                g0 += hwo;
                g1 += hwo;
                k += wstep;
            }
        }
    }
    dx_store_px(q0, ci, a0);
    dx_store_px(q0, ci + 4u, a1);
    dx_store_px(q1, ci, b0);
    dx_store_px(q1, ci + 4u, b1);
}

var<workgroup> red: array<vec4<f32>, WG * 9u>;   // [invocation][9 taps], DW_CH output channels each

// Kernel row ky of one dw work item: the input row `xr`, `g` the segment's dy for 4 channels.
fn dw_row(t: ptr<function, array<vec4<f32>, 9>>, g: ptr<function, array<vec4<f32>, SEG>>, s: u32,
          ky: u32, xr: u32, xc: u32) {
    let nx = (SEG - 1u) * s + 3u;
    let wl = p.w - 1u;
    var xv: array<f32, 2u * SEG + 1u>;
    for (var j = 0u; j < nx; j++) {
        xv[j] = src[xr + min(xc + j, wl)];
    }
    for (var kx = 0u; kx < 3u; kx++) {
        var a = (*t)[ky * 3u + kx];
        for (var i = 0u; i < SEG; i++) {
            a = fma(vec4<f32>(xv[i * s + kx]), (*g)[i], a);
        }
        (*t)[ky * 3u + kx] = a;
    }
}

fn dw_seg(wg: vec3<u32>, li: u32, s: u32) {
    let hw = p.h * p.w;
    let hwo = p.ho * p.wo;
    let nseg = (p.wo + SEG - 1u) / SEG;
    let ci = wg.x;
    let co = wg.y * DW_CH;
    let last = p.c_out - 1u;
    let cp = vec4<u32>(min(co, last), min(co + 1u, last), min(co + 2u, last), min(co + 3u, last))
        * hwo;
    let rs = p.ho * nseg;
    let first = wg.z * p.nb;
    let end = min(p.n, first + p.nb);
    var b = li / rs;
    let r = li - b * rs;
    b += first;
    var oy = r / nseg;
    var sx = r - oy * nseg;
    let wol = p.wo - 1u;
    var t: array<vec4<f32>, 9>;
    // A uniform trip count, so the barrier below is in uniform control flow.
    let iters = ((end - first) * rs + WG - 1u) / WG;
    for (var it = 0u; it < iters; it++) {
        if (b < end) {
            let ox0 = sx * SEG;
            // dy of the 4 channels at the segment's pixels; pixels past the row are zero.
            var g: array<vec4<f32>, SEG>;
            let gb = p.aux_off + b * p.c_out * hwo + oy * p.wo;
            for (var i = 0u; i < SEG; i++) {
                let o = gb + min(ox0 + i, wol);
                let v = vec4<f32>(aux[o + cp.x], aux[o + cp.y], aux[o + cp.z], aux[o + cp.w]);
                g[i] = select(vec4<f32>(0.0), v, ox0 + i <= wol);
            }
            let xr = p.src_off + (b * p.c_in + ci) * hw + oy * s * p.w;
            dw_row(&t, &g, s, 0u, xr, ox0 * s);
            dw_row(&t, &g, s, 1u, xr + p.w, ox0 * s);
            dw_row(&t, &g, s, 2u, xr + 2u * p.w, ox0 * s);
        }
        // Next item WG on, in (sample, row, segment) digits; each stays below twice its base.
        sx += p.step_x;
        if (sx >= nseg) { sx -= nseg; oy += 1u; }
        oy += p.step_y;
        if (oy >= p.ho) { oy -= p.ho; b += 1u; }
        b += p.step_b;
    }
    let o = li * 9u;
    red[o] = t[0];
    red[o + 1u] = t[1];
    red[o + 2u] = t[2];
    red[o + 3u] = t[3];
    red[o + 4u] = t[4];
    red[o + 5u] = t[5];
    red[o + 6u] = t[6];
    red[o + 7u] = t[7];
    red[o + 8u] = t[8];
    workgroupBarrier();
    if (li < 9u) {
        var sum = vec4<f32>(0.0);
        for (var i = 0u; i < WG; i++) {
            sum += red[i * 9u + li];
        }
        for (var c = 0u; c < 4u; c++) {
            if (co + c < p.c_out) {
                let idx = p.dst_off + (wg.z * p.c_out + co + c) * p.c_in * 9u + ci * 9u + li;
                var v = sum[c];
                if (p.acc != 0u) { v += dst[idx]; }
                dst[idx] = v;
            }
        }
    }
}

@compute @workgroup_size(WG)
fn conv2d_dw_s1(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    dw_seg(wg, li, 1u);
}

@compute @workgroup_size(WG)
fn conv2d_dw_s2(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    dw_seg(wg, li, 2u);
}
