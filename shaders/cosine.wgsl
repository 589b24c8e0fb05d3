// cosine loss over rows of pred, targ [n, f]: loss = mean_i 2 - 2 cos(pred_i, targ_i), targ a
// stop-gradient target. Norms are clamped to at least COSINE_EPS (src/backend/loss.rs) before dividing, as F.normalize does
// (x / max(|x|, 1e-12)); the clamp has no gradient.
struct Params {
    n: u32, f: u32, p_off: u32, t_off: u32,
    out_off: u32, acc: u32, scale: f32, _pad: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> pred: array<f32>;
@group(0) @binding(2) var<storage, read> targ: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

var<workgroup> red: array<vec4<f32>, WG>;

fn tree(li: u32, v: vec4<f32>) -> vec4<f32> {
    red[li] = v;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w >>= 1u) {
        if (li < w) { red[li] += red[li + w]; }
        workgroupBarrier();
    }
    return red[0];
}

// One workgroup: each invocation takes whole rows (strided), then a tree over the row losses.
@compute @workgroup_size(WG)
fn cosine_fwd(@builtin(local_invocation_index) li: u32) {
    var s = 0.0;
    for (var r = li; r < p.n; r += WG) {
        var d = 0.0;
        var pp = 0.0;
        var tt = 0.0;
        for (var j = 0u; j < p.f; j++) {
            let a = pred[p.p_off + r * p.f + j];
            let b = targ[p.t_off + r * p.f + j];
            d += a * b;
            pp += a * a;
            tt += b * b;
        }
        s += 2.0 - 2.0 * d / (max(sqrt(pp), COSINE_EPS) * max(sqrt(tt), COSINE_EPS));
    }
    let t = tree(li, vec4<f32>(s, 0.0, 0.0, 0.0));
    if (li == 0u) { out[p.out_off] = t.x / f32(p.n); }
}

// One workgroup per row: dp (+)= -2 scale / n (targ / (|p| |t|) - cos pred / |p|^2).
@compute @workgroup_size(WG)
fn cosine_bwd(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) li: u32) {
    let row = wg.x + wg.y * nwg.x;
    let live = row < p.n;
    let base = row * p.f;
    var s = vec4<f32>(0.0);
    if (live) {
        for (var j = li; j < p.f; j += WG) {
            let a = pred[p.p_off + base + j];
            let b = targ[p.t_off + base + j];
            s += vec4<f32>(a * b, a * a, b * b, 0.0);
        }
    }
    let t = tree(li, s);
    if (!live) { return; }
    let pn = sqrt(t.y);
    let np = max(pn, COSINE_EPS);
    let nt = max(sqrt(t.z), COSINE_EPS);
    let k = -2.0 * p.scale / f32(p.n);
    let ct = k / (np * nt);
    var cp = 0.0;
    if (pn > COSINE_EPS) { cp = k * t.x / (np * nt) / (np * np); }
    for (var j = li; j < p.f; j += WG) {
        var g = ct * targ[p.t_off + base + j] - cp * pred[p.p_off + base + j];
        if (p.acc != 0u) { g += out[p.out_off + base + j]; }
        out[p.out_off + base + j] = g;
    }
}
