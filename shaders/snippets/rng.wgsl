// The counter-based RNG, the same function as backend::rl::draw on the host, injected before
// sample.wgsl (shader_constants in src/backend/gpu/mod.rs). pcg: PCG's RXS-M-XS output permutation
// of one LCG step; u32 arithmetic wraps in WGSL.
fn pcg(x: u32) -> u32 {
    let s = x * 747796405u + 2891336453u;
    let w = ((s >> ((s >> 28u) + 4u)) ^ s) * 277803737u;
    return (w >> 22u) ^ w;
}

fn draw(seed: u32, counter: u32, stream: u32, j: u32) -> u32 {
    return pcg(pcg(pcg(pcg(j) ^ stream) ^ counter) ^ seed);
}
