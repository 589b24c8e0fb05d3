// adam: PyTorch's Adam (no weight decay) over up to 16 ranges of flat buffers in one dispatch.
// Invocation t walks the ranges' lengths to find its range and element, so elements outside every
// range are never touched. The step's bias corrections [1 / (1 - b1^t), sqrt(1 - b2^t)] are read
// from `bias` (computed on the host in f64, as PyTorch does), so the uniform block stays the same
// from step to step; the step size is lr * bias[0].
struct Params {
    n_ranges: u32, total: u32, p_off: u32, g_off: u32,
    m_off: u32, v_off: u32, b1: f32, b2: f32,
    eps: f32, bias_off: u32, _p0: u32, _p1: u32,
    offs: array<vec4<u32>, 4>,     // range r is offs[r / 4][r % 4], likewise below
    lens: array<vec4<u32>, 4>,
    lr: array<vec4<f32>, 4>,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> grads: array<f32>;
@group(0) @binding(2) var<storage, read> bias: array<f32>;
@group(0) @binding(3) var<storage, read_write> params: array<f32>;
@group(0) @binding(4) var<storage, read_write> m: array<f32>;
@group(0) @binding(5) var<storage, read_write> v: array<f32>;

@compute @workgroup_size(WG)
fn adam(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = gid.x + gid.y * nwg.x * WG;
    if (t >= p.total) { return; }
    var start = 0u;
    var r = 0u;
    for (; r < p.n_ranges; r++) {
        let len = p.lens[r >> 2u][r & 3u];
        if (t < start + len) { break; }
        start += len;
    }
    if (r >= p.n_ranges) { return; }
    let e = p.offs[r >> 2u][r & 3u] + (t - start);
    let g = grads[p.g_off + e];
    let mi = p.b1 * m[p.m_off + e] + (1.0 - p.b1) * g;
    let vi = p.b2 * v[p.v_off + e] + (1.0 - p.b2) * g * g;
    m[p.m_off + e] = mi;
    v[p.v_off + e] = vi;
    let step_size = p.lr[r >> 2u][r & 3u] * bias[p.bias_off];
    let pi = params[p.p_off + e];
    params[p.p_off + e] = pi - step_size * mi / (sqrt(vi) / bias[p.bias_off + 1u] + p.eps);
}
