// gather_rows: out[i, :] = src[idx[i], :] for rows of d values (state observations drawn from the
// replay). An index past the source is written as zeros (the CPU twin reports it as an error).
struct Params {
    n: u32, d: u32, rows: u32, src_off: u32,
    idx_off: u32, out_off: u32, _p0: u32, _p1: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> idx: array<u32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn gather_rows(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i < p.n * p.d) {
        let r = i / p.d;
        let c = i - r * p.d;
        let s = idx[p.idx_off + r];
        var v = 0.0;
        if (s < p.rows) {
            v = src[p.src_off + s * p.d + c];
        }
        out[p.out_off + i] = v;
    }
}
