#!/usr/bin/env bash
# The GPU check, for a machine with a real GPU, no Rust toolchain and no network, in 300 s
# (DEVICE_CHECK_SECONDS), so that two tries fit in one 15-minute lease:
#   scripts/device-check.sh PACK OUT      (PACK from scripts/device-pack.sh)
# Steps, most valuable first, each with its own timeout and its figures on disk when it ends:
#   1. adapters (`pcr-gpu devices --json`); no discrete, integrated or virtual GPU: OUT/no-gpu.txt
#      (what was found and where the Vulkan driver was looked for) and exit 3, within 30 s;
#   2. `bench update` pcr and rad at batch 512 / 108 with the gemm kernels (the default), beside
#      benches/torch_reference.py on CUDA (PyTorch's default TF32 and strict fp32);
#   3. the same cases with the direct kernels (PCR_KERNELS=direct);
#   4. steps 2 and 3 at 128 / 84;
#   5. the per-pipeline profile at 512 / 108, each kernel set;
#   6. the kernel and agent tests on the GPU with wgpu's shader bounds checks;
#   7. cartpole-swingup pcr from pixels at the paper's settings for the time left.
# OUT/summary.md (card and driver, the update table beside PyTorch, the top pipelines, test counts,
# evaluation returns) is rewritten after every step; at most 8 files go in OUT, the most a device
# call brings back. DEVICE_CHECK_DRY_RUN=1 runs every step on the CPU adapter (lavapipe) at tiny
# shapes, PyTorch on the CPU, in under 3 minutes: scripts/test does so, to keep this script honest.
# Exit: 0 done (a step's failure is in the summary), 2 bad arguments, 3 no GPU.
set -uo pipefail
pack="$(cd "${1:?usage: device-check.sh PACK OUT}" 2>/dev/null && pwd)" || { echo "device-check: no pack folder ${1}: run scripts/device-pack.sh first" >&2; exit 2; }
out="${2:?usage: device-check.sh PACK OUT}"
bin="$pack/bin/pcr-gpu"
[ -x "$bin" ] || { echo "device-check: $bin missing: rebuild the pack with scripts/device-pack.sh" >&2; exit 2; }
mkdir -p "$out" && out="$(cd "$out" && pwd)"
rm -f "$out"/{summary.md,log.txt,steps.jsonl,devices.json,no-gpu.txt,bench.jsonl,tests.txt,train.txt,metrics.jsonl}
dry=${DEVICE_CHECK_DRY_RUN:-0}
budget=${DEVICE_CHECK_SECONDS:-300}
case "$budget" in '' | *[!0-9]*) echo "device-check: DEVICE_CHECK_SECONDS=$budget is not a whole number of seconds" >&2; exit 2 ;; esac
start=$(date +%s)
elapsed() { echo $(($(date +%s) - start)); }
left() { echo $((budget - $(elapsed))); }
log() { echo "[$(elapsed) s] $*" | tee -a "$out/log.txt" >&2; }

# The Python for the PyTorch rows: PYTHON, else (a dry run) the repository's torch venv
# (scripts/torch-venv) beside the script, else python3 (the device image's has PyTorch).
py=${PYTHON:-python3}
if [ -z "${PYTHON:-}" ] && [ "$dry" = 1 ] && [ -x "$(dirname "$0")/../.venv-torch/bin/python" ]; then
    py="$(cd "$(dirname "$0")/.." && pwd)/.venv-torch/bin/python"
fi
summarise() { python3 "$pack/device-summary.py" "$out" "$dry" "$budget" "${iters:-}" "${warmup:-}" 2>>"$out/log.txt" || log "summary failed"; }

# Loaders: the device image has the NVIDIA driver but maybe not the Vulkan and EGL loaders.
set_env=()
if [ "$dry" != 1 ]; then
    if ls "$pack"/debs/*.deb >/dev/null 2>&1 && ! ldconfig -p 2>/dev/null | grep -q libvulkan.so.1; then
        for f in "$pack"/debs/*.deb; do dpkg -x "$f" /; done
        ldconfig
        log "unpacked the loader packages from $pack/debs"
    fi
    nv=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
    if [ -f "$nv" ] && [ -z "${VK_DRIVER_FILES:-}" ]; then
        export VK_DRIVER_FILES=$nv
        export __EGL_VENDOR_LIBRARY_FILENAMES=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
        set_env+=("VK_DRIVER_FILES=$VK_DRIVER_FILES" "__EGL_VENDOR_LIBRARY_FILENAMES=$__EGL_VENDOR_LIBRARY_FILENAMES")
    fi
fi
export PCR_ASSETS_DIR="$pack/assets" MUJOCO_GL=egl
set_env+=("PCR_ASSETS_DIR=$PCR_ASSETS_DIR" "MUJOCO_GL=egl")

# step NAME SECONDS CMD...: CMD under min(SECONDS, the time left); skipped when under 5 s are left.
# One line per step in steps.jsonl, then the summary is rewritten.
step() {
    local name=$1 want=$2 t rc t0
    shift 2
    t=$(left)
    [ "$t" -lt "$want" ] || t=$want
    if [ "$t" -lt 5 ]; then
        log "$name: skipped (budget spent)"
        echo "{\"step\":\"$name\",\"status\":\"skipped\",\"seconds\":0}" >>"$out/steps.jsonl"
        return 0
    fi
    log "$name (at most $t s)"
    t0=$(date +%s)
    # A fresh bash runs the step (functions and settings exported), so timeout can stop it whole.
    timeout -k 5 "$t" bash -c '"$@"' "$name" "$@"
    rc=$?
    local status=ok
    [ "$rc" = 0 ] || status="exit $rc"
    [ "$rc" = 124 ] && status="timed out after $t s"
    echo "{\"step\":\"$name\",\"status\":\"$status\",\"seconds\":$(($(date +%s) - t0))}" >>"$out/steps.jsonl"
    log "$name: $status"
    summarise
    return 0
}

# 1. A GPU or a stop.
has_gpu() {
    python3 - "$out/devices.json" "$dry" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
ok = {"DiscreteGpu", "IntegratedGpu", "VirtualGpu"} | ({"Cpu"} if sys.argv[2] == "1" else set())
sys.exit(0 if any(r.get("device_type") in ok and not r.get("unusable") for r in rows) else 1)
PY
}
log "adapters"
timeout -k 2 20 "$bin" devices --json >"$out/devices.json" 2>>"$out/log.txt"
devices_rc=$?
if [ "$devices_rc" != 0 ] || ! has_gpu; then
    {
        echo "device-check: no usable GPU adapter (discrete, integrated or virtual) was found, so nothing was measured."
        echo "The fix is a Vulkan driver for the GPU: its ICD file (e.g. VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json) and the Vulkan loader (libvulkan.so.1)."
        echo
        echo "## pcr-gpu devices --json (exit $devices_rc)"
        cat "$out/devices.json"
        echo
        echo "## ldconfig -p | grep -i vulkan"
        ldconfig -p 2>/dev/null | grep -i vulkan || echo "(nothing: no Vulkan loader)"
        echo
        echo "## ICD files looked for"
        for d in ${VK_DRIVER_FILES:+$(echo "$VK_DRIVER_FILES" | tr ':' ' ')} /usr/local/nvidia/share/vulkan/icd.d /etc/vulkan/icd.d /usr/share/vulkan/icd.d /usr/local/share/vulkan/icd.d; do
            if [ -d "$d" ]; then
                for f in "$d"/*.json; do [ -f "$f" ] && { echo "### $f"; cat "$f"; echo; }; done
                ls "$d"/*.json >/dev/null 2>&1 || echo "### $d: no .json files"
            elif [ -f "$d" ]; then
                echo "### $d"; cat "$d"; echo
            else
                echo "### $d: absent"
            fi
        done
        echo
        echo "## nvidia-smi"
        if command -v nvidia-smi >/dev/null 2>&1; then timeout 10 nvidia-smi 2>&1; else echo "(not installed)"; fi
        echo
        echo "## environment set by device-check.sh"
        printf '%s\n' "${set_env[@]}"
        echo "VK_DRIVER_FILES=${VK_DRIVER_FILES:-(unset)}"
    } >"$out/no-gpu.txt" 2>&1
    echo "{\"step\":\"devices\",\"status\":\"no GPU\",\"seconds\":$(elapsed)}" >>"$out/steps.jsonl"
    summarise
    log "no GPU adapter: see $out/no-gpu.txt; stopping (exit 3)"
    exit 3
fi
detail=""
if [ "$dry" != 1 ] && command -v nvidia-smi >/dev/null 2>&1; then
    detail=$(timeout 10 nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>&1 | head -1 | tr -d '"\\')
    log "nvidia-smi: $detail"
fi
echo "{\"step\":\"devices\",\"status\":\"ok\",\"seconds\":$(elapsed),\"nvidia_smi\":\"$detail\"}" >>"$out/steps.jsonl"
summarise

# The shapes: the paper's (512 / 108) and a smaller one (128 / 84); tiny ones for the dry run.
if [ "$dry" = 1 ]; then
    # GPU tuning on lavapipe too, so PCR_KERNELS picks between the two sets as on a GPU.
    export PCR_TUNING=gpu
    big="4 32" small="2 24" iters=1 warmup=0 torch_dev=cpu torch_threads="--threads 2"
    kernel_tests="matmul::matmul_gemm_at_any_view_offset conv2d::conv2d_odd_shapes_gpu_matches_cpu"
    agent_tests="agent::gpu_and_cpu_give_the_same_update"
    # Small networks, 10 updates, one-episode evaluations: lavapipe acts at ~0.3 s a step at the
    # paper's sizes.
    train_args="--env-steps 2000 --set batch_size=4 --set init_steps=240 --set eval_episodes=1 --set hidden_dim=32 --set num_filters=4 --set feature_dim=8"
else
    big="512 108" small="128 84" iters=10 warmup=2 torch_dev=cuda torch_threads=""
    # Every kernel test; the agent's GPU tests (those that start the CLI need this machine's paths).
    kernel_tests=""
    agent_tests="agent:: replay::chunked run::resumed_state_run_on_the_gpu"
    train_args="--env-steps 100000"
fi
export dry out bin iters warmup py torch_dev torch_threads pack kernel_tests agent_tests train_args

# `bench update` of one variant at one shape with one kernel set: one JSON line into bench.jsonl,
# tagged with the kernel set.
bench() {  # KERNELS VARIANT BATCH IMAGE [extra args]
    local k=$1 v=$2 n=$3 i=$4 line
    shift 4
    line=$(PCR_KERNELS=$k "$bin" bench update --backend gpu --variant "$v" --batch "$n" --image-size "$i" --iters "$iters" --warmup "$warmup" "$@" 2>>"$out/log.txt" | tail -1)
    case "$line" in "{"*) echo "$line" | sed "s/^{/{\"kernels\":\"$k\",/" >>"$out/bench.jsonl" ;; *) return 1 ;; esac
}
# PyTorch's rows for one shape: both variants, both precisions, in one process.
torch_rows() {  # BATCH IMAGE
    local n=$1 i=$2
    [ -f "$pack/benches/torch_reference.py" ] || { log "no benches/torch_reference.py in the pack"; return 1; }
    # shellcheck disable=SC2086
    PYTHONUNBUFFERED=1 "$py" "$pack/benches/torch_reference.py" --device "$torch_dev" $torch_threads \
        --cases "pcr:$n:$i:default,pcr:$n:$i:strict,rad:$n:$i:default,rad:$n:$i:strict" \
        --iters "$iters" --warmup "$warmup" 2>>"$out/log.txt" | grep '^{' >>"$out/bench.jsonl"
}
# The per-pipeline profile at one shape, one kernel set: its pipelines as JSON lines in bench.jsonl.
profile() {  # KERNELS BATCH IMAGE
    local k=$1 n=$2 i=$3 err
    err=$(mktemp)
    PCR_KERNELS=$k "$bin" bench update --backend gpu --variant pcr --batch "$n" --image-size "$i" --iters 1 --warmup "$warmup" --profile \
        2>"$err" >/dev/null
    local rc=$?
    grep '^{"pipeline"' "$err" | sed "s/^{/{\"profile\":\"pcr $n\/$i\",\"kernels\":\"$k\",/" >>"$out/bench.jsonl"
    grep -v '^{"pipeline"' "$err" >>"$out/log.txt"
    rm -f "$err"
    return $rc
}

# The tests, with wgpu's shader bounds checks; each binary's output under a header in tests.txt.
tests() {  # NAME BINARY [args]
    local name=$1 exe=$2
    shift 2
    echo "=== $name" >>"$out/tests.txt"
    PCR_SHADER_CHECKS=1 "$exe" "$@" >>"$out/tests.txt" 2>&1
}
# cartpole-swingup pcr from pixels; stderr in train.txt, metrics.jsonl copied out at the end.
train() {  # SECONDS: the run's own limit, so its metrics are copied out after a stop at the limit
    local limit=$1 run t0
    [ "$limit" -ge 5 ] || limit=5
    run=$(mktemp -d)/run
    t0=$(date +%s)
    # The dry run trains under lavapipe's own tuning (acting is several times faster there).
    [ "$dry" = 1 ] && unset PCR_TUNING
    # Each stderr line with the seconds since the start, so the summary has wall times.
    # shellcheck disable=SC2086
    timeout -k 5 "$limit" "$bin" train --task cartpole-swingup --variant pcr --backend gpu $train_args \
        --set checkpoint_every=1000000 --out "$run" 2>&1 >/dev/null |
        while IFS= read -r l; do echo "$(($(date +%s) - t0)) $l"; done >>"$out/train.txt"
    local rc=${PIPESTATUS[0]}
    # Stopped at its limit (124) is the expected end on a GPU: 100k env steps take longer.
    [ "$rc" = 124 ] && echo "$(($(date +%s) - t0)) device-check: stopped at the step's limit of $limit s" >>"$out/train.txt" && rc=0
    cp "$run/metrics.jsonl" "$out/metrics.jsonl" 2>/dev/null
    rm -rf "$(dirname "$run")"
    return "$rc"
}
export -f bench torch_rows profile tests train log elapsed
export start

# 2-5. The update benchmarks and profiles.
set -- $big
B=$1 S=$2
step "bench pcr $B/$S gemm" 60 bench gemm pcr "$B" "$S"
step "bench rad $B/$S gemm" 60 bench gemm rad "$B" "$S"
step "pytorch $B/$S" 90 torch_rows "$B" "$S"
step "bench pcr $B/$S direct" 60 bench direct pcr "$B" "$S"
step "bench rad $B/$S direct" 60 bench direct rad "$B" "$S"
set -- $small
b=$1 s=$2
for k in gemm direct; do
    step "bench pcr $b/$s $k" 40 bench $k pcr "$b" "$s"
    step "bench rad $b/$s $k" 40 bench $k rad "$b" "$s"
done
step "pytorch $b/$s" 60 torch_rows "$b" "$s"
step "profile pcr $B/$S gemm" 40 profile gemm "$B" "$S"
step "profile pcr $B/$S direct" 40 profile direct "$B" "$S"

# 6. The tests.
# shellcheck disable=SC2086
step "kernel tests" 90 tests kernels "$pack/bin/kernels-tests" --test-threads 4 $kernel_tests
# shellcheck disable=SC2086
step "agent tests" 90 tests agent "$pack/bin/train-tests" --test-threads 2 $agent_tests

# 7. Training for what is left (a run too short to reach its first evaluation teaches nothing).
if [ "$(left)" -ge 40 ] || [ "$dry" = 1 ]; then
    # The step's cap leaves the run's own limit 15 s to end and copy its metrics.
    step "train cartpole-swingup pcr pixels" $(($(left) - 5)) train $(($(left) - 20))
else
    log "train: skipped ($(left) s left)"
    echo "{\"step\":\"train cartpole-swingup pcr pixels\",\"status\":\"skipped\",\"seconds\":0}" >>"$out/steps.jsonl"
fi
summarise
log "done in $(elapsed) s: $out/summary.md"
cat "$out/summary.md"
