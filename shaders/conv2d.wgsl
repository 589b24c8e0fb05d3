// conv2d: 3x3, stride 1 or 2, no padding, NCHW, weight [c_out, c_in, 3, 3]. No workgroup memory in
// the forward and input-gradient kernels (costly on lavapipe); no atomics anywhere.
//   conv2d_fwd — y = conv(x, w) + b as an implicit GEMM: a workgroup owns 128 output pixels x 8
//                output channels, an invocation 2 pixels x 8 channels in vec4 registers; the im2col
//                index is stepped through the 3x3 window, never stored. Lanes differ by pixel, so
//                the weight loads are uniform across a workgroup.
//   conv2d_dx  — dx as a direct gather, the same shape turned around: an invocation owns 2 input
//                pixels x 8 input channels and sums over the taps and output channels that reach
//                them (a tap outside dy, or off the stride-2 grid, reads a valid address and is
//                zeroed).
//   conv2d_dw  — dw as an implicit GEMM reduced over batch x output pixels: a workgroup owns one
//                input channel's 9 taps x 4 output channels; its 64 invocations stride over the
//                pixels, then 9 of them sum the 64 partials from workgroup memory in a fixed order.
// Bindings: fwd (x, w, b, y), dx (dy, w, -, dx), dw (x, -, dy, dw); unused slots repeat an input.
struct Params {
    n: u32, c_in: u32, h: u32, w: u32,
    c_out: u32, ho: u32, wo: u32, stride: u32,
    src_off: u32, wts_off: u32, aux_off: u32, dst_off: u32,
    acc: u32,
    // conv2d_dw: 64 output pixels as (samples, rows, columns), for stepping without divisions.
    step_b: u32, step_y: u32, step_x: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> wts: array<f32>;
@group(0) @binding(3) var<storage, read> aux: array<f32>;
@group(0) @binding(4) var<storage, read_write> dst: array<f32>;

// Offset in x of the window origin of output pixel q (flat over n, ho, wo).
fn fwd_origin(q: u32) -> u32 {
    let hwo = p.ho * p.wo;
    let b = q / hwo;
    let r = q - b * hwo;
    let oy = r / p.wo;
    let ox = r - oy * p.wo;
    return p.src_off + b * p.c_in * p.h * p.w + (oy * p.w + ox) * p.stride;
}

fn fwd_store(q: u32, co: u32, v: vec4<f32>) {
    let hwo = p.ho * p.wo;
    if (q >= p.n * hwo) { return; }
    let b = q / hwo;
    let base = p.dst_off + (b * p.c_out + co) * hwo + (q - b * hwo);
    for (var c = 0u; c < 4u; c++) {
        if (co + c < p.c_out) {
            dst[base + c * hwo] = v[c] + aux[p.aux_off + co + c];
        }
    }
}

@compute @workgroup_size(64)
fn conv2d_fwd(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let npix = p.n * p.ho * p.wo;
    let hw = p.h * p.w;
    let kk = p.c_in * 9u;
    let q0 = wg.x * 128u + li;
    let q1 = q0 + 64u;
    // Pixels past the end read a clamped (valid) window and are never stored: the loop stays
    // branch-free. Likewise channels past c_out read the last channel's weights.
    var x0 = fwd_origin(min(q0, npix - 1u));
    var x1 = fwd_origin(min(q1, npix - 1u));
    let co = wg.y * 8u;
    let last = p.c_out - 1u;
    let w0 = p.wts_off + min(co, last) * kk;
    let w1 = p.wts_off + min(co + 1u, last) * kk;
    let w2 = p.wts_off + min(co + 2u, last) * kk;
    let w3 = p.wts_off + min(co + 3u, last) * kk;
    let w4 = p.wts_off + min(co + 4u, last) * kk;
    let w5 = p.wts_off + min(co + 5u, last) * kk;
    let w6 = p.wts_off + min(co + 6u, last) * kk;
    let w7 = p.wts_off + min(co + 7u, last) * kk;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var b0 = vec4<f32>(0.0);
    var b1 = vec4<f32>(0.0);
    let plane_step = hw - 3u * p.w;
    var k = 0u;
    for (var ci = 0u; ci < p.c_in; ci++) {
        for (var ky = 0u; ky < 3u; ky++) {
            for (var kx = 0u; kx < 3u; kx++) {
                let wl = vec4<f32>(wts[w0 + k], wts[w1 + k], wts[w2 + k], wts[w3 + k]);
                let wh = vec4<f32>(wts[w4 + k], wts[w5 + k], wts[w6 + k], wts[w7 + k]);
                let v0 = vec4<f32>(src[x0 + kx]);
                let v1 = vec4<f32>(src[x1 + kx]);
                a0 = fma(v0, wl, a0);
                a1 = fma(v0, wh, a1);
                b0 = fma(v1, wl, b0);
                b1 = fma(v1, wh, b1);
                k += 1u;
            }
            x0 += p.w;
            x1 += p.w;
        }
        x0 += plane_step;
        x1 += plane_step;
    }
    fwd_store(q0, co, a0);
    fwd_store(q0, co + 4u, a1);
    fwd_store(q1, co, b0);
    fwd_store(q1, co + 4u, b1);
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
// from, and whether there is one.
fn dx_tap(iy: u32, ix: u32, ky: u32, kx: u32) -> vec2<u32> {
    let ny = i32(iy) - i32(ky);
    let nx = i32(ix) - i32(kx);
    let sh = p.stride - 1u;
    let m = i32(sh);
    let oy = ny >> sh;
    let ox = nx >> sh;
    let ok = ny >= 0 && nx >= 0 && (ny & m) == 0 && (nx & m) == 0 && oy < i32(p.ho)
        && ox < i32(p.wo);
    return vec2<u32>(select(0u, u32(oy) * p.wo + u32(ox), ok), u32(ok));
}

fn dx_store(q: u32, ci: u32, v: vec4<f32>) {
    let hw = p.h * p.w;
    if (q >= p.n * hw) { return; }
    let b = q / hw;
    let base = p.dst_off + (b * p.c_in + ci) * hw + (q - b * hw);
    for (var c = 0u; c < 4u; c++) {
        if (ci + c < p.c_in) {
            var x = v[c];
            if (p.acc != 0u) { x += dst[base + c * hw]; }
            dst[base + c * hw] = x;
        }
    }
}

@compute @workgroup_size(64)
fn conv2d_dx(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let hw = p.h * p.w;
    let hwo = p.ho * p.wo;
    let npx = p.n * hw;
    let q0 = wg.x * 128u + li;
    let q1 = q0 + 64u;
    let e0 = dx_pixel(min(q0, npx - 1u));
    let e1 = dx_pixel(min(q1, npx - 1u));
    let d0 = p.src_off + e0.x * p.c_out * hwo;
    let d1 = p.src_off + e1.x * p.c_out * hwo;
    let ci = wg.y * 8u;
    let last = p.c_in - 1u;
    let w0 = p.wts_off + min(ci, last) * 9u;
    let w1 = p.wts_off + min(ci + 1u, last) * 9u;
    let w2 = p.wts_off + min(ci + 2u, last) * 9u;
    let w3 = p.wts_off + min(ci + 3u, last) * 9u;
    let w4 = p.wts_off + min(ci + 4u, last) * 9u;
    let w5 = p.wts_off + min(ci + 5u, last) * 9u;
    let w6 = p.wts_off + min(ci + 6u, last) * 9u;
    let w7 = p.wts_off + min(ci + 7u, last) * 9u;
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
                let wl = vec4<f32>(wts[w0 + k], wts[w1 + k], wts[w2 + k], wts[w3 + k]);
                let wh = vec4<f32>(wts[w4 + k], wts[w5 + k], wts[w6 + k], wts[w7 + k]);
                let v0 = vec4<f32>(select(0.0, src[g0], ok0));
                let v1 = vec4<f32>(select(0.0, src[g1], ok1));
                a0 = fma(v0, wl, a0);
                a1 = fma(v0, wh, a1);
                b0 = fma(v1, wl, b0);
                b1 = fma(v1, wh, b1);
                g0 += hwo;
                g1 += hwo;
                k += wstep;
            }
        }
    }
    dx_store(q0, ci, a0);
    dx_store(q0, ci + 4u, a1);
    dx_store(q1, ci, b0);
    dx_store(q1, ci + 4u, b1);
}

var<workgroup> red: array<vec4<f32>, 576>;   // [64 invocations][9 taps], 4 output channels each

@compute @workgroup_size(64)
fn conv2d_dw(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let hw = p.h * p.w;
    let hwo = p.ho * p.wo;
    let ci = wg.x;
    let co = wg.y * 4u;
    let last = p.c_out - 1u;
    let c0 = min(co, last) * hwo;
    let c1 = min(co + 1u, last) * hwo;
    let c2 = min(co + 2u, last) * hwo;
    let c3 = min(co + 3u, last) * hwo;
    var b = li / hwo;
    let r = li - b * hwo;
    var oy = r / p.wo;
    var ox = r - oy * p.wo;
    var t0 = vec4<f32>(0.0);
    var t1 = vec4<f32>(0.0);
    var t2 = vec4<f32>(0.0);
    var t3 = vec4<f32>(0.0);
    var t4 = vec4<f32>(0.0);
    var t5 = vec4<f32>(0.0);
    var t6 = vec4<f32>(0.0);
    var t7 = vec4<f32>(0.0);
    var t8 = vec4<f32>(0.0);
    let w1 = p.w;
    let w2 = 2u * p.w;
    loop {
        if (b >= p.n) { break; }
        let xb = p.src_off + (b * p.c_in + ci) * hw + (oy * p.w + ox) * p.stride;
        let gb = p.aux_off + b * p.c_out * hwo + oy * p.wo + ox;
        let g = vec4<f32>(aux[gb + c0], aux[gb + c1], aux[gb + c2], aux[gb + c3]);
        t0 = fma(vec4<f32>(src[xb]), g, t0);
        t1 = fma(vec4<f32>(src[xb + 1u]), g, t1);
        t2 = fma(vec4<f32>(src[xb + 2u]), g, t2);
        t3 = fma(vec4<f32>(src[xb + w1]), g, t3);
        t4 = fma(vec4<f32>(src[xb + w1 + 1u]), g, t4);
        t5 = fma(vec4<f32>(src[xb + w1 + 2u]), g, t5);
        t6 = fma(vec4<f32>(src[xb + w2]), g, t6);
        t7 = fma(vec4<f32>(src[xb + w2 + 1u]), g, t7);
        t8 = fma(vec4<f32>(src[xb + w2 + 2u]), g, t8);
        // Next pixel 64 on: each digit stays below twice its base, so one carry each.
        ox += p.step_x;
        if (ox >= p.wo) { ox -= p.wo; oy += 1u; }
        oy += p.step_y;
        if (oy >= p.ho) { oy -= p.ho; b += 1u; }
        b += p.step_b;
    }
    let o = li * 9u;
    red[o] = t0;
    red[o + 1u] = t1;
    red[o + 2u] = t2;
    red[o + 3u] = t3;
    red[o + 4u] = t4;
    red[o + 5u] = t5;
    red[o + 6u] = t6;
    red[o + 7u] = t7;
    red[o + 8u] = t8;
    workgroupBarrier();
    if (li < 9u) {
        var s = vec4<f32>(0.0);
        for (var i = 0u; i < 64u; i++) {
            s += red[i * 9u + li];
        }
        for (var c = 0u; c < 4u; c++) {
            if (co + c < p.c_out) {
                let idx = p.dst_off + ((co + c) * p.c_in + ci) * 9u + li;
                var v = s[c];
                if (p.acc != 0u) { v += dst[idx]; }
                dst[idx] = v;
            }
        }
    }
}
