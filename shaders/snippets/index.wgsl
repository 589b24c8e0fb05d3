// elem: the element a 1-D kernel's invocation handles, rebuilt from a 2-D grid of WG-wide workgroups
// (groups_1d and groups_rows on the host split a long range over y), injected before the files that
// use it (shader_constants in src/backend/gpu/mod.rs).
fn elem(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}
