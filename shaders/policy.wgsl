// policy: RAD's squashed-Gaussian head over x[n, 2a] = (mu | log_std_raw) per row.
//   log_std = MIN + (MAX - MIN)(tanh(raw) + 1) / 2, u = mu + exp(log_std) eps, action = tanh(u),
//   logp = sum(-eps^2 / 2 - log_std) - a log(2 pi) / 2 - sum log(relu(1 - action^2) + SQUASH_EPS),
//   or with exact = 1 the last sum exact: log(1 - tanh(u)^2) = 2 (log 2 - |u| - log(1 + exp(-2 |u|))).
// One invocation per row (a is small: 1..6). Every output goes through the one read_write binding
// `y` at its own offset, so outputs that are ranges of one buffer take one dispatch; outputs in
// different buffers take one dispatch each, `mask` saying which this one writes.
struct Params {
    n: u32, a: u32, mask: u32, acc: u32,          // mask: 1 action, 2 logp, 4 mean_action
    x_off: u32, eps_off: u32, act_off: u32, dact_off: u32,
    dlogp_off: u32, y_act: u32, y_logp: u32, y_mean: u32,
    y_dx: u32, exact: u32, _p1: u32, _p2: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> eps: array<f32>;
@group(0) @binding(3) var<storage, read> act: array<f32>;
@group(0) @binding(4) var<storage, read> dact: array<f32>;
@group(0) @binding(5) var<storage, read> dlogp: array<f32>;
@group(0) @binding(6) var<storage, read_write> y: array<f32>;

// LOG_STD_MIN, LOG_STD_MAX and SQUASH_EPS come from src/backend/rl.rs.
const HALF_LOG_2PI: f32 = 0.9189385332046727;
const LN_2: f32 = 0.6931471805599453;

@compute @workgroup_size(WG)
fn policy_fwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = elem(gid, nwg);
    if (i >= p.n) { return; }
    let a = p.a;
    let xr = p.x_off + i * 2u * a;
    var lp = -f32(a) * HALF_LOG_2PI;
    for (var j = 0u; j < a; j++) {
        let mu = x[xr + j];
        let ls = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (tanh_s(x[xr + a + j]) + 1.0);
        let e = eps[p.eps_off + i * a + j];
        let u = mu + exp(ls) * e;
        let ac = tanh_s(u);
        var log_det = log(max(1.0 - ac * ac, 0.0) + SQUASH_EPS);
        if (p.exact != 0u) {
            let au = abs(u);
            log_det = 2.0 * (LN_2 - au - log(1.0 + exp(-2.0 * au)));
        }
        lp = lp - 0.5 * e * e - ls - log_det;
        if ((p.mask & 1u) != 0u) { y[p.y_act + i * a + j] = ac; }
        if ((p.mask & 4u) != 0u) { y[p.y_mean + i * a + j] = tanh_s(mu); }
    }
    if ((p.mask & 2u) != 0u) { y[p.y_logp + i] = lp; }
}

// dx (+)= d/dx [sum(daction * action) + sum(dlogp * logp)], eps fixed, action from the forward.
@compute @workgroup_size(WG)
fn policy_bwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = elem(gid, nwg);
    if (i >= p.n) { return; }
    let a = p.a;
    let xr = p.x_off + i * 2u * a;
    let dr = p.y_dx + i * 2u * a;
    let dl = dlogp[p.dlogp_off + i];
    for (var j = 0u; j < a; j++) {
        let t = tanh_s(x[xr + a + j]);
        let ls = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (t + 1.0);
        let e = eps[p.eps_off + i * a + j];
        let ac = act[p.act_off + i * a + j];
        let q = 1.0 - ac * ac;
        var g_act = dact[p.dact_off + i * a + j];
        // relu's gradient is 0 at and below 0.
        if (q > 0.0) { g_act += dl * 2.0 * ac / (q + SQUASH_EPS); }
        var g_u = g_act * q;
        // exact: d/du of -log(1 - tanh(u)^2) is 2 tanh(u).
        if (p.exact != 0u) { g_u = dact[p.dact_off + i * a + j] * q + dl * 2.0 * ac; }
        let g_ls = g_u * exp(ls) * e - dl;
        let g_raw = g_ls * 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (1.0 - t * t);
        var g_mu_out = g_u;
        var g_raw_out = g_raw;
        if (p.acc != 0u) {
            g_mu_out += y[dr + j];
            g_raw_out += y[dr + a + j];
        }
        y[dr + j] = g_mu_out;
        y[dr + a + j] = g_raw_out;
    }
}
