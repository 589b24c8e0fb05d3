// temperature: SAC's alpha pieces from logp[n], alpha = exp(log_alpha[0]):
//   dlogp[i] = alpha / n, entropy = -mean(logp), dlog_alpha = alpha (entropy - target).
// One workgroup: each invocation sums a strided share of logp, then a tree in workgroup memory (no
// atomics, so the same bits every run). Outputs go through the one read_write binding `y` at their
// own offsets, `mask` saying which this dispatch writes (1 dlogp, 2 dlog_alpha, 4 entropy); outputs
// in different buffers take one dispatch each.
struct Params {
    n: u32, mask: u32, lp_off: u32, la_off: u32,
    y_dlogp: u32, y_dla: u32, y_ent: u32, target_entropy: f32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> logp: array<f32>;
@group(0) @binding(2) var<storage, read> log_alpha: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

var<workgroup> part: array<f32, WG>;

@compute @workgroup_size(WG)
fn temperature(@builtin(local_invocation_index) li: u32) {
    var s = 0.0;
    for (var i = li; i < p.n; i += WG) {
        s += logp[p.lp_off + i];
    }
    part[li] = s;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w >>= 1u) {
        if (li < w) { part[li] += part[li + w]; }
        workgroupBarrier();
    }
    let alpha = exp(log_alpha[p.la_off]);
    let nf = f32(p.n);
    if ((p.mask & 1u) != 0u) {
        for (var i = li; i < p.n; i += WG) {
            y[p.y_dlogp + i] = alpha / nf;
        }
    }
    if (li == 0u) {
        let ent = -(part[0] / nf);
        if ((p.mask & 2u) != 0u) { y[p.y_dla] = alpha * (ent - p.target_entropy); }
        if ((p.mask & 4u) != 0u) { y[p.y_ent] = ent; }
    }
}
