#!/usr/bin/env bash
# Gathers into one folder (default .devpack/, git-ignored) what scripts/device-check.sh needs on a
# machine with a real GPU but no Rust toolchain and no network: the release binary and the test
# binaries (built here, x86-64), libmujoco beside them (the binaries' rpath includes $ORIGIN), the
# suite XMLs, the Vulkan/EGL loader packages, the PyTorch reference, the check and its summary.
# At most 56 MiB: a device call carries 64 MiB, the project's own tracked files included.
#   scripts/device-pack.sh [DIR]            the pack for a GPU machine
#   scripts/device-pack.sh --debug [DIR]    links to the debug binaries `cargo test` built, for
#                                           DEVICE_CHECK_DRY_RUN=1 on this machine (no release build)
set -euo pipefail
cd "$(dirname "$0")/.."
debug=0
if [ "${1:-}" = --debug ]; then debug=1; shift; fi
pack="${1:-.devpack}"
limit_mib=56
scripts/setup >/dev/null
profile=release
[ "$debug" = 1 ] && profile=debug
cargo_flags=()
if [ "$debug" = 1 ]; then
    # The binary `cargo test` builds beside the integration tests, with the dev-dependencies'
    # features unified: a plain `cargo build` would rebuild wgpu and naga without them (minutes).
    cargo test --no-run --quiet --test train
else
    cargo_flags=(--release)
    cargo build --release --bin pcr-gpu
fi
rm -rf "$pack"
mkdir -p "$pack/bin" "$pack/assets" "$pack/benches"
# The test binaries; cargo prints their paths as JSON (and builds them if they are not there).
test_exe() {
    cargo test "${cargo_flags[@]}" --no-run --test "$1" --message-format=json 2>/dev/null |
        python3 -c 'import sys, json
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m.get("profile", {}).get("test"):
        print(m["executable"])' | tail -1
}
for t in kernels train; do
    exe=$(test_exe "$t")
    [ -n "$exe" ] || { echo "device-pack: no test binary for $t" >&2; exit 1; }
    if [ "$debug" = 1 ]; then ln -s "$exe" "$pack/bin/$t-tests"; else cp "$exe" "$pack/bin/$t-tests"; fi
done
if [ "$debug" = 1 ]; then
    # Links: the debug binaries find libmujoco through their absolute rpath into .deps/.
    ln -s "$PWD/target/$profile/pcr-gpu" "$pack/bin/pcr-gpu"
    ln -s "$PWD/.deps/dm_control" "$pack/assets/dm_control"
else
    cp "target/$profile/pcr-gpu" "$pack/bin/"
    strip "$pack"/bin/* 2>/dev/null || true
    cp -a .deps/mujoco/lib/libmujoco.so* "$pack/bin/"
    mkdir -p "$pack/assets/dm_control"
    cp -a .deps/dm_control/suite "$pack/assets/dm_control/"
    # The loaders the device image may lack (it has the NVIDIA driver).
    mkdir -p "$pack/debs"
    o='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64-lists'
    mkdir -p /tmp/amd64-lists/partial
    apt-get $o update -qq >/dev/null 2>&1 || true
    (cd "$pack/debs" && apt-get $o download -qq libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2 >/dev/null 2>&1) ||
        echo "device-pack: could not download the loader .debs; device-check.sh will rely on the machine's" >&2
fi
cp benches/torch_reference.py "$pack/benches/"
cp scripts/device-check.sh scripts/device-summary.py "$pack/"
echo "$(git describe --always --dirty 2>/dev/null || echo unknown) ($profile build, packed $(date -u +%Y-%m-%dT%H:%MZ))" >"$pack/VERSION"
size=$(du -sm "$pack" | cut -f1)
echo "device-pack: $pack is ${size} MiB (limit ${limit_mib} MiB)"
if [ "$size" -gt "$limit_mib" ]; then
    echo "device-pack: over the ${limit_mib} MiB limit: a device call carries 64 MiB with the project's own files" >&2
    exit 1
fi
