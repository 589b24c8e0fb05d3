// augment: uint8 frames (4 per u32, little-endian) gathered per sample into out[n, stack * channels,
// out, out] as f32 / 255, cropped (an out x out window at the offset) or translated (the frame pasted
// into a zero out x out canvas at the offset). One invocation per output element.
// The host checks lengths only: frame indices and offsets are clamped here so that bad ones give
// wrong values, never out-of-bounds reads.
struct Params {
    n: u32, stack: u32, channels: u32, src: u32,
    out: u32, mode: u32, nframes: u32, total: u32,       // mode: 0 crop, 1 translate
    fr_off: u32, idx_off: u32, ofs_off: u32, out_off: u32,
    max_ofs: u32, _p0: u32, _p1: u32, _p2: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> frames: array<u32>;
@group(0) @binding(2) var<storage, read> idx: array<u32>;
@group(0) @binding(3) var<storage, read> offsets: array<u32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(256)
fn augment(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= p.total) { return; }
    let o = p.out;
    let xx = i % o;
    let r1 = i / o;
    let yy = r1 % o;
    let plane = r1 / o;                          // (sample, stacked channel)
    let sc = p.stack * p.channels;
    let s = plane / sc;
    let ch = plane % sc;
    let k = ch / p.channels;
    let c = ch % p.channels;
    let f = min(idx[p.idx_off + s * p.stack + k], p.nframes - 1u);
    let row = min(offsets[p.ofs_off + 2u * s], p.max_ofs);
    let col = min(offsets[p.ofs_off + 2u * s + 1u], p.max_ofs);
    var sy = yy + row;
    var sx = xx + col;
    var inside = true;
    if (p.mode == 1u) {
        inside = yy >= row && xx >= col && yy - row < p.src && xx - col < p.src;
        sy = yy - row;
        sx = xx - col;
    }
    var v = 0.0;
    if (inside) {
        let b = f * (p.channels * p.src * p.src) + (c * p.src + sy) * p.src + sx;
        let w = frames[p.fr_off + (b >> 2u)];
        v = f32((w >> (8u * (b & 3u))) & 255u) / 255.0;
    }
    y[p.out_off + i] = v;
}
