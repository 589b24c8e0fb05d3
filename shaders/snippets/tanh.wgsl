// tanh_s: the shaders' one tanh (policy, tanh), injected before the files that use it
// (shader_constants in src/backend/gpu/mod.rs). Not the built-in, whose precision is the driver's
// (some evaluate (e^2x - 1) / (e^2x + 1), inf / inf past |x| ~ 44). Taylor series to v^13 below 0.5
// (relative error ~1e-7), exp of a non-positive argument above (exactly +-1 once it underflows).
fn tanh_s(v: f32) -> f32 {
    let av = abs(v);
    if (av < 0.5) {
        let v2 = v * v;
        var q = 21844.0 / 6081075.0;
        q = q * v2 - 1382.0 / 155925.0;
        q = q * v2 + 62.0 / 2835.0;
        q = q * v2 - 17.0 / 315.0;
        q = q * v2 + 2.0 / 15.0;
        q = q * v2 - 1.0 / 3.0;
        q = q * v2 + 1.0;
        return v * q;
    }
    // 1 - 2e / (1 + e), not (1 - e) / (1 + e): near saturation the small term is exact to an ulp
    // and one rounding to 1 - it gives the nearest f32, where the quotient's three roundings reach
    // 1 a few ulps early (and RAD's correction 1 - a^2 then turns 0 where the CPU's is not).
    let e = exp(-2.0 * av);
    let t = 1.0 - 2.0 * e / (1.0 + e);
    return select(-t, t, v >= 0.0);
}
