// ema: target = tau * online + (1 - tau) * target over up to 16 ranges in one dispatch, tau per
// range. Invocation t walks the ranges' lengths to find its element (see adam.wgsl).
struct Params {
    n_ranges: u32, total: u32, on_off: u32, tg_off: u32,
    offs: array<vec4<u32>, 4>,
    lens: array<vec4<u32>, 4>,
    tau: array<vec4<f32>, 4>,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> online: array<f32>;
@group(0) @binding(2) var<storage, read_write> target_: array<f32>;

@compute @workgroup_size(WG)
fn ema(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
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
    let tau = p.tau[r >> 2u][r & 3u];
    target_[p.tg_off + e] = tau * online[p.on_off + e] + (1.0 - tau) * target_[p.tg_off + e];
}
