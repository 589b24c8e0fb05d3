#!/usr/bin/env bash
# Gathers into one folder (default .devpack/, git-ignored) what scripts/device-check.sh needs on a
# machine with a real GPU but no Rust toolchain and no network: the release binary and the test
# binaries (built here, x86-64), libmujoco beside them (the binaries' rpath includes $ORIGIN), the
# suite XMLs, the Vulkan/EGL loader packages, and the PyTorch reference. Must stay under 60 MiB.
set -euo pipefail
cd "$(dirname "$0")/.."
pack="${1:-.devpack}"
scripts/setup
cargo build --release
rm -rf "$pack"
mkdir -p "$pack/bin" "$pack/assets/dm_control" "$pack/debs" "$pack/benches"
cp target/release/pcr-gpu "$pack/bin/"
# The test binaries, release-built; cargo prints their paths as JSON.
for t in kernels train; do
    exe=$(cargo test --release --no-run --test "$t" --message-format=json 2>/dev/null |
        python3 -c 'import sys, json
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and "test" in m.get("profile", {}) and m["profile"]["test"]:
        print(m["executable"])' | tail -1)
    [ -n "$exe" ] || { echo "device-pack: no test binary for $t" >&2; exit 1; }
    cp "$exe" "$pack/bin/$t-tests"
done
strip "$pack"/bin/* 2>/dev/null || true
cp -a .deps/mujoco/lib/libmujoco.so* "$pack/bin/"
cp -a .deps/dm_control/suite "$pack/assets/dm_control/"
cp benches/torch_reference.py "$pack/benches/" 2>/dev/null || echo "device-pack: benches/torch_reference.py missing; the PyTorch rows will be skipped" >&2
cp scripts/device-check.sh "$pack/"
# The loaders the device README names (its image has the NVIDIA driver but maybe not these).
o='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64-lists'
mkdir -p /tmp/amd64-lists/partial
apt-get $o update -qq >/dev/null 2>&1 || true
(cd "$pack/debs" && apt-get $o download -qq libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2 >/dev/null 2>&1) ||
    echo "device-pack: could not download the loader .debs; device-check.sh will rely on the machine's" >&2
size=$(du -sm "$pack" | cut -f1)
echo "device-pack: $pack is ${size} MiB"
if [ "$size" -ge 60 ]; then
    echo "device-pack: over the 60 MiB budget" >&2
    exit 1
fi
