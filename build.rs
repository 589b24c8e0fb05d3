// Embeds an rpath to MuJoCo's library (unpacked by scripts/setup into .deps/mujoco/lib, a path
// .cargo/config.toml hands to mujoco-rs), so binaries and tests start without LD_LIBRARY_PATH.
// `$ORIGIN` comes second so a binary copied beside libmujoco.so.* (scripts/device-pack.sh) finds it.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
    println!("cargo::rustc-link-arg=-Wl,-rpath,$ORIGIN");
}
