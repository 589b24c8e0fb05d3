// layernorm over the rows of x[n, f]: y = (x - mean) * rstd * gain + bias, rstd = 1 / sqrt(var + eps)
// with the biased variance (PyTorch's), in two passes for accuracy.
// Every output goes through the one read_write binding `out`, at the offsets in Params, and `mask`
// says which this dispatch writes: outputs that share a buffer are bound once, and the host gives
// outputs in different buffers a dispatch each (recomputing the cheap row statistics).
// Reductions are trees in workgroup memory: the same bits every run.
struct Params {
    n: u32, f: u32, x_off: u32, gain_off: u32,
    bias_off: u32, mean_off: u32, rstd_off: u32, dy_off: u32,   // mean/rstd: outputs of fwd, inputs of bwd
    y_off: u32, dx_off: u32, dg_off: u32, db_off: u32,          // into `out`
    mask: u32, acc: u32, eps: f32, _pad: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> gain: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read> mean: array<f32>;
@group(0) @binding(5) var<storage, read> rstd: array<f32>;
@group(0) @binding(6) var<storage, read> dy: array<f32>;
@group(0) @binding(7) var<storage, read_write> out: array<f32>;

var<workgroup> red: array<vec2<f32>, WG>;

// The workgroup's sum of v; every invocation must call it (it has barriers).
fn tree(li: u32, v: vec2<f32>) -> vec2<f32> {
    red[li] = v;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w >>= 1u) {
        if (li < w) { red[li] += red[li + w]; }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();   // all have read red[0] before the next tree overwrites it
    return r;
}

// One workgroup per row. mask: 1 y, 2 mean, 4 rstd.
@compute @workgroup_size(WG)
fn layernorm_fwd(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_index) li: u32) {
    let row = wg.x + wg.y * nwg.x;
    let live = row < p.n;   // uniform over the workgroup: all reach the barriers
    let base = p.x_off + row * p.f;
    let ff = f32(p.f);
    var s = 0.0;
    if (live) {
        for (var j = li; j < p.f; j += WG) { s += x[base + j]; }
    }
    let m = tree(li, vec2<f32>(s, 0.0)).x / ff;
    var v = 0.0;
    if (live) {
        for (var j = li; j < p.f; j += WG) {
            let d = x[base + j] - m;
            v += d * d;
        }
    }
    let r = 1.0 / sqrt(tree(li, vec2<f32>(v, 0.0)).x / ff + p.eps);
    if (!live) { return; }
    if ((p.mask & 1u) != 0u) {
        for (var j = li; j < p.f; j += WG) {
            out[p.y_off + row * p.f + j] =
                (x[base + j] - m) * r * gain[p.gain_off + j] + bias[p.bias_off + j];
        }
    }
    if (li == 0u) {
        if ((p.mask & 2u) != 0u) { out[p.mean_off + row] = m; }
        if ((p.mask & 4u) != 0u) { out[p.rstd_off + row] = r; }
    }
}

// dx, one workgroup per row: with xhat = (x - mean) rstd and g = dy gain,
// dx (+)= rstd (g - mean_row(g) - xhat mean_row(g xhat)).
@compute @workgroup_size(WG)
fn layernorm_bwd_dx(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                    @builtin(local_invocation_index) li: u32) {
    let row = wg.x + wg.y * nwg.x;
    let live = row < p.n;
    let base = row * p.f;
    var m = 0.0;
    var r = 0.0;
    var s = vec2<f32>(0.0);
    if (live) {
        m = mean[p.mean_off + row];
        r = rstd[p.rstd_off + row];
        for (var j = li; j < p.f; j += WG) {
            let xh = (x[p.x_off + base + j] - m) * r;
            let g = dy[p.dy_off + base + j] * gain[p.gain_off + j];
            s += vec2<f32>(g, g * xh);
        }
    }
    let t = tree(li, s) / f32(p.f);
    if (!live) { return; }
    for (var j = li; j < p.f; j += WG) {
        let xh = (x[p.x_off + base + j] - m) * r;
        let g = dy[p.dy_off + base + j] * gain[p.gain_off + j];
        out[p.dx_off + base + j] = r * (g - t.x - xh * t.y);
    }
}

// dgain (+)= sum_rows(dy xhat), dbias (+)= sum_rows(dy): one workgroup per feature, a tree over the
// rows. mask: 1 dgain, 2 dbias.
@compute @workgroup_size(WG)
fn layernorm_bwd_param(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                       @builtin(local_invocation_index) li: u32) {
    let col = wg.x + wg.y * nwg.x;
    let live = col < p.f;
    var s = vec2<f32>(0.0);
    if (live) {
        for (var i = li; i < p.n; i += WG) {
            let d = dy[p.dy_off + i * p.f + col];
            let xh = (x[p.x_off + i * p.f + col] - mean[p.mean_off + i]) * rstd[p.rstd_off + i];
            s += vec2<f32>(d * xh, d);
        }
    }
    let t = tree(li, s);
    if (!live || li != 0u) { return; }
    if ((p.mask & 1u) != 0u) {
        var g = t.x;
        if (p.acc != 0u) { g += out[p.dg_off + col]; }
        out[p.dg_off + col] = g;
    }
    if ((p.mask & 2u) != 0u) {
        var b = t.y;
        if (p.acc != 0u) { b += out[p.db_off + col]; }
        out[p.db_off + col] = b;
    }
}
