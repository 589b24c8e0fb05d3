// augment: uint8 frames (4 per u32, little-endian, each from a whole word on) gathered per sample
// into out[n, stack * channels, out, out] as f32 / 255, cropped (an out x out window at the offset), translated (the frame pasted
// into a zero out x out canvas at the offset) or shifted (an out x out window at the offset of the
// frame padded by max_ofs / 2 with its edge pixels repeated; out = src). The frames come in chunks (buffers of their own, as no
// device binds the whole store): one dispatch per chunk, which writes the planes whose frame id lies
// in [first, first + span] and leaves the others to the other chunks' dispatches. A workgroup row is
// one (sample, stack slot), so that test is uniform across the workgroup and a plane of another
// chunk costs one index read. x: a few workgroups per row, striding over the plane's elements
// (channels x out x out); few, as each chunk's dispatch launches every row's workgroups.
// The host checks lengths only: offsets are clamped here and a frame id past the chunk's frames
// reads as zeros, so that bad ones give wrong values, never out-of-bounds reads. Byte addresses are
// relative to the chunk, so no frame id overflows them.
struct Params {
    n: u32, stack: u32, channels: u32, src: u32,
    out: u32, mode: u32, first: u32, span: u32,          // mode: 0 crop, 1 translate, 2 shift; span: ids - 1
    nframes: u32, plane: u32, fr_off: u32, idx_off: u32,
    ofs_off: u32, out_off: u32, max_ofs: u32, stride: u32,  // stride: bytes from frame to frame
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> frames: array<u32>;
@group(0) @binding(2) var<storage, read> idx: array<u32>;
@group(0) @binding(3) var<storage, read> offsets: array<u32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WG)
fn augment(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>,
           @builtin(num_workgroups) nwg: vec3<u32>) {
    let row = wg.y + wg.z * nwg.y;               // sample * stack + stack slot
    if (row >= p.n * p.stack) { return; }
    let f = idx[p.idx_off + row];
    if (f < p.first || f - p.first > p.span) { return; }
    let lf = f - p.first;
    let s = row / p.stack;
    let r = min(offsets[p.ofs_off + 2u * s], p.max_ofs);
    let col = min(offsets[p.ofs_off + 2u * s + 1u], p.max_ofs);
    let o = p.out;
    // The plane's elements, strided over the row's nwg.x workgroups. The element's (channel, row,
    // column) is carried from one step to the next by adding the stride's own (channel, row,
    // column) with carries: one division per lane, none per element.
    let step = nwg.x * WG;
    let e0 = wg.x * WG + lid.x;
    let dx = step % o;
    let dy = (step / o) % o;
    let dc = step / (o * o);
    var xx = e0 % o;
    var yy = (e0 / o) % o;
    var c = e0 / (o * o);
    for (var e = e0; e < p.plane; e += step) {
        var sy = yy + r;
        var sx = xx + col;
        var inside = lf < p.nframes;
        if (p.mode == 1u) {
            inside = inside && yy >= r && xx >= col && yy - r < p.src && xx - col < p.src;
            sy = yy - r;
            sx = xx - col;
        } else if (p.mode == 2u) {
            let pad = p.max_ofs / 2u;
            sy = min(max(sy, pad) - pad, p.src - 1u);
            sx = min(max(sx, pad) - pad, p.src - 1u);
        }
        var v = 0.0;
        if (inside) {
            let b = lf * p.stride + (c * p.src + sy) * p.src + sx;
            let w = frames[p.fr_off + (b >> 2u)];
            v = f32((w >> (8u * (b & 3u))) & 255u) / 255.0;
        }
        y[p.out_off + row * p.plane + e] = v;
        xx += dx;
        yy += dy;
        if (xx >= o) { xx -= o; yy += 1u; }
        c += dc;
        if (yy >= o) { yy -= o; c += 1u; }
    }
}
