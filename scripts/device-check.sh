#!/usr/bin/env bash
# One command for a machine with a real GPU, no Rust toolchain and no network, within 9 minutes:
# adapters, the kernel tests on the GPU (with wgpu's shader bounds checks), `bench update` at batch
# 512 / 108 and 128 / 84 with the GPU-shaped kernels (v2) and the first ones (v1, PCR_KERNELS=v1)
# beside benches/torch_reference.py on CUDA, each kernel set's per-pipeline profile at 512 / 108,
# then cartpole-swingup from pixels with the paper's settings for the time that is left (100k env
# steps if it can). Every figure goes as JSON into OUT; a short table goes to stdout.
#   scripts/device-check.sh PACK OUT     (PACK from scripts/device-pack.sh)
set -uo pipefail
pack="$(cd "${1:?usage: device-check.sh PACK OUT}" && pwd)"
out="${2:?usage: device-check.sh PACK OUT}"
mkdir -p "$out"
start=$(date +%s)
budget=${DEVICE_CHECK_SECONDS:-540}
left() { echo $((budget - ($(date +%s) - start))); }
log() { echo "[$(($(date +%s) - start)) s] $*" | tee -a "$out/log.txt"; }

if [ -d "$pack/debs" ] && ls "$pack"/debs/*.deb >/dev/null 2>&1 && ! ldconfig -p | grep -q libvulkan.so.1; then
    for f in "$pack"/debs/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
if [ -f /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ] && [ -z "${VK_DRIVER_FILES:-}" ]; then
    export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
    export __EGL_VENDOR_LIBRARY_FILENAMES=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
fi
export PCR_ASSETS_DIR="$pack/assets" MUJOCO_GL=egl
bin="$pack/bin/pcr-gpu"
py=${PYTHON:-python3}

log "adapters"
"$bin" devices --json >"$out/devices.json" 2>>"$out/log.txt"
"$bin" devices 2>/dev/null | head -3

log "kernel tests on the GPU adapter (shader bounds checks on)"
PCR_SHADER_CHECKS=1 timeout 150 "$pack/bin/kernels-tests" --test-threads 4 >"$out/kernels-tests.txt" 2>&1
echo "kernels-tests exit $?: $(grep -E '^test result' "$out/kernels-tests.txt" | tail -1)" | tee -a "$out/log.txt"

# The whole update on the GPU against the CPU (the tuned path a GPU takes, and the tiny nets).
log "agent tests on the GPU adapter"
timeout 150 "$pack/bin/train-tests" gpu --test-threads 2 >"$out/train-tests-gpu.txt" 2>&1
echo "train-tests (gpu) exit $?: $(grep -E '^test result' "$out/train-tests-gpu.txt" | tail -1)" | tee -a "$out/log.txt"

: >"$out/bench-update.jsonl"
# Each line is tagged with the kernel set it ran ("kernels": "v2", "v1", or "v2-split256": v2 with
# matmul K-splits from k = 256 rather than 2048, PCR_SPLIT_MIN_K, the A/B docs/kernels.md asks for).
bench() {  # kernels variant batch image iters [extra args]
    local tag=$1 v=$2 n=$3 i=$4 it=$5 k=$1 split=2048
    shift 5
    if [ "$tag" = v2-split256 ]; then k=v2 split=256; fi
    PCR_SPLIT_MIN_K=$split PCR_KERNELS=$k timeout 90 "$bin" bench update --backend gpu --variant "$v" --batch "$n" --image-size "$i" --iters "$it" "$@" \
        2>>"$out/log.txt" | tail -1 | sed "s/^{/{\"kernels\":\"$tag\",/"
}
for case in "pcr 512 108" "rad 512 108" "pcr 128 84" "rad 128 84"; do
    set -- $case
    [ "$(left)" -gt 300 ] || break
    log "bench update $1 batch $2 image $3, kernels v2 and v1"
    bench v2 "$1" "$2" "$3" 20 >>"$out/bench-update.jsonl"
    [ "$1" = pcr ] && bench v1 "$1" "$2" "$3" 20 >>"$out/bench-update.jsonl"
    [ "$1 $2" = "pcr 512" ] && bench v2-split256 "$1" "$2" "$3" 20 >>"$out/bench-update.jsonl"
    if [ -f "$pack/benches/torch_reference.py" ] && $py -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)' 2>/dev/null; then
        for prec in default strict; do
            timeout 90 $py "$pack/benches/torch_reference.py" --device cuda --precision "$prec" --variant "$1" --batch "$2" --image-size "$3" --iters 20 2>>"$out/log.txt" | tail -1 >>"$out/bench-update.jsonl"
        done
    fi
done

# Where the time goes at the paper's size (per-pipeline GPU time), for each kernel set.
: >"$out/bench-update-variants.jsonl"
for k in v2 v1; do
    [ "$(left)" -gt 330 ] || break
    log "profile pcr 512/108, kernels $k"
    PCR_KERNELS=$k timeout 60 "$bin" bench update --backend gpu --variant pcr --batch 512 --image-size 108 --iters 3 --profile \
        2>"$out/profile-pcr-512-$k.txt" | tail -1 | sed "s/^{/{\"kernels\":\"$k\",\"profiled\":true,/" >>"$out/bench-update-variants.jsonl"
    grep '^{"pipeline"' "$out/profile-pcr-512-$k.txt" >"$out/profile-pcr-512-$k.jsonl"
    head -6 "$out/profile-pcr-512-$k.jsonl"
done

t=$(($(left) - 20))
if [ "$t" -gt 60 ]; then
    log "train cartpole-swingup pcr pixels, paper settings, for at most $t s"
    rm -rf "$out/run"
    timeout "$t" "$bin" train --task cartpole-swingup --variant pcr --backend gpu --env-steps 100000 \
        --set checkpoint_every=1000000 --out "$out/run" >"$out/train-summary.json" 2>"$out/train-stderr.txt"
    echo "train exit $?" | tee -a "$out/log.txt"
    cp "$out/run/metrics.jsonl" "$out/metrics.jsonl" 2>/dev/null
    rm -rf "$out/run"
fi

$py - "$out" <<'PY' || true
import json, sys, os
out = sys.argv[1]
print(f"{'case':<22}{'backend':<14}{'ms/update':>10}{'host ms':>9}{'GFLOP/s':>10}{'of peak':>9}{'dispatches':>11}")
for l in open(os.path.join(out, "bench-update.jsonl")):
    try:
        r = json.loads(l)
    except ValueError:
        continue
    case = f"{r['variant']} {r['batch']}/{r['image_size']}"
    b = r["backend"] + ("-" + r["precision"] if "precision" in r else "") + ("-" + r["kernels"] if "kernels" in r else "")
    pf = r.get("peak_fraction")
    host = r.get("host_ms", float("nan"))
    d = r.get("dispatches")
    print(f"{case:<22}{b:<14}{r['median_ms']:>10.1f}{host:>9.1f}{r['gflops']:>10.0f}{(pf or float('nan')):>9.2f}{(d or float('nan')):>11.0f}")
m = os.path.join(out, "metrics.jsonl")
if os.path.exists(m):
    ev = [json.loads(l) for l in open(m) if '"eval"' in l]
    for e in ev:
        print(f"eval at {e['env_step']} env steps: {e['mean_return']:.1f}")
PY
log "done"
