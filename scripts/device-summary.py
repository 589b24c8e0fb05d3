"""OUT/summary.md from what scripts/device-check.sh has written so far into OUT (run after every
step, so a kill keeps a summary of everything done before it). Standard library only: it runs on
the device machine's Python and on this one's.

    python3 scripts/device-summary.py OUT DRY BUDGET ITERS WARMUP
"""
import json
import os
import re
import sys


def jsonl(path):
    rows = []
    if not os.path.exists(path):
        return rows
    with open(path, errors="replace") as f:
        for line in f:
            line = line.strip()
            if line.startswith("{"):
                try:
                    rows.append(json.loads(line))
                except ValueError:
                    pass  # a line torn by a kill
    return rows


def num(x, fmt):
    return "-" if x is None else format(x, fmt)


def card(out, steps):
    adapters = jsonl(os.path.join(out, "devices.json"))
    chosen = next((a for a in adapters if a.get("selected")), adapters[0] if adapters else None)
    lines = []
    if chosen:
        lines.append(f"{chosen['name']} ({chosen['backend']}, {chosen['device_type']}; "
                     f"driver {chosen['driver']} {chosen['driver_info']})".replace(" )", ")"))
    smi = next((s.get("nvidia_smi") for s in steps if s.get("step") == "devices" and s.get("nvidia_smi")), None)
    return (lines[0] if lines else "no adapter"), smi, adapters


def update_table(rows, iters, warmup):
    ours = [r for r in rows if "kernels" in r and "pipeline" not in r]
    torch = {(r["variant"], r["batch"], r["image_size"], r.get("precision")): r
             for r in rows if str(r.get("backend", "")).startswith("torch")}
    if not ours and not torch:
        return ["No update benchmark has finished yet."]
    out = ["| case | kernels | ms / update | GFLOP/s | of peak | dispatches | host ms "
           "| PyTorch default ms | ours / default | PyTorch fp32 ms | ours / fp32 |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in ours:
        key = (r["variant"], r["batch"], r["image_size"])
        tf = torch.get(key + ("default",))
        st = torch.get(key + ("strict",))
        ms = r["median_ms"]
        out.append(
            f"| {r['variant']} {r['batch']}/{r['image_size']} | {r['kernels']} | {ms:.2f} | {r['gflops']:.3g} "
            f"| {num(r.get('peak_fraction'), '.3f')} | {num(r.get('dispatches'), '.0f')} | {num(r.get('host_ms'), '.2f')} "
            f"| {num(tf and tf['median_ms'], '.2f')} | {num(tf and ms / tf['median_ms'], '.2f')} "
            f"| {num(st and st['median_ms'], '.2f')} | {num(st and ms / st['median_ms'], '.2f')} |")
    for (v, n, s, p), r in torch.items():
        out.append(f"| {v} {n}/{s} | PyTorch {'default' if p == 'default' else 'fp32 (strict)'} "
                   f"| {r['median_ms']:.2f} | {r['gflops']:.3g} | {num(r.get('peak_fraction'), '.3f')} | - | - | | | | |")
    adapters = sorted({r.get("adapter", "?") for r in ours} | {r.get("adapter", "?") for r in torch.values()})
    out.append("")
    out.append(f"ms / update: median of {iters} timed updates after {warmup} warm-up updates. Of peak: against each "
               "side's own probe (pcr-gpu: an FMA loop; PyTorch: a strict fp32 matmul). PyTorch default: "
               "its own settings, TF32 in cuDNN's convolutions and none in matmuls; fp32: TF32 off "
               "everywhere. Ours / PyTorch below 1: pcr-gpu is faster. Devices: " + "; ".join(adapters) + ".")
    return out


def profiles(rows):
    groups = {}
    for r in rows:
        if "pipeline" in r:
            groups.setdefault((r["profile"], r["kernels"]), []).append(r)
    out = []
    for (case, k), ps in groups.items():
        ps.sort(key=lambda p: -p["total_ms"])
        total = sum(p["total_ms"] for p in ps)
        out.append(f"{case}, {k} kernels: {len(ps)} pipelines, {total:.2f} ms of GPU time over the "
                   "profiled updates; the five largest:")
        out.append("")
        out.append("| pipeline | calls | total ms | mean ms | share |")
        out.append("|---|---|---|---|---|")
        for p in ps[:5]:
            out.append(f"| {p['pipeline']} | {p['calls']} | {p['total_ms']:.3f} | {p['mean_ms']:.4f} | {p['share']:.3f} |")
        out.append("")
    return out or ["No profile has finished yet."]


def tests(out_dir):
    path = os.path.join(out_dir, "tests.txt")
    if not os.path.exists(path):
        return ["No tests have run yet."]
    sections, name = {}, None
    for line in open(path, errors="replace"):
        if line.startswith("=== "):
            name = line[4:].strip()
            sections[name] = []
        elif name:
            sections[name].append(line)
    out = ["| tests | passed | failed | ignored | filtered out | result |", "|---|---|---|---|---|---|"]
    for name, lines in sections.items():
        res = [l for l in lines if l.startswith("test result:")]
        if res:
            m = {k: int(v) for v, k in re.findall(r"(\d+) (passed|failed|ignored|filtered out)", res[-1])}
            verdict = "ok" if "test result: ok" in res[-1] else "FAILED"
        else:  # killed before the end: count what was reported
            m = {"passed": sum(l.rstrip().endswith("... ok") for l in lines),
                 "failed": sum(l.rstrip().endswith("... FAILED") for l in lines)}
            verdict = "did not finish"
        failed = [l.split()[1] for l in lines if l.startswith("test ") and l.rstrip().endswith("FAILED")]
        out.append(f"| {name} | {m.get('passed', 0)} | {m.get('failed', 0)} | {m.get('ignored', 0)} "
                   f"| {m.get('filtered out', 0)} | {verdict}{': ' + ', '.join(failed[:5]) if failed else ''} |")
    return out


def training(out_dir):
    evals = [r for r in jsonl(os.path.join(out_dir, "metrics.jsonl")) if r.get("kind") == "eval"]
    wall, last = {}, None
    path = os.path.join(out_dir, "train.txt")
    if os.path.exists(path):
        for line in open(path, errors="replace"):
            m = re.match(r"(\d+) env step (\d+): evaluation mean return", line)
            if m:
                wall[int(m.group(2))] = int(m.group(1))
            m = re.match(r"(\d+) env step (\d+)/(\d+)", line)
            if m:
                last = (int(m.group(1)), int(m.group(2)))
    if not evals and not os.path.exists(path):
        return ["Training has not run."]
    out = ["| env step | mean return | returns | wall s |", "|---|---|---|---|"]
    for e in evals:
        rets = ", ".join(f"{x:.1f}" for x in e.get("returns", []))
        out.append(f"| {e['env_step']} | {e['mean_return']:.1f} | {rets} | {wall.get(e['env_step'], '-')} |")
    if last:
        out.append("")
        out.append(f"Last progress line: env step {last[1]} at {last[0]} s.")
    if not evals:
        out.append("")
        out.append("No evaluation finished (see train.txt).")
    return out


def main():
    out, dry, budget, iters, warmup = sys.argv[1], sys.argv[2] == "1", sys.argv[3], sys.argv[4], sys.argv[5]
    steps = jsonl(os.path.join(out, "steps.jsonl"))
    name, smi, adapters = card(out, steps)
    version = "unknown"
    vpath = os.path.join(os.path.dirname(os.path.abspath(__file__)), "VERSION")
    if os.path.exists(vpath):
        version = open(vpath).read().strip()
    rows = jsonl(os.path.join(out, "bench.jsonl"))
    md = [f"# pcr-gpu device check: {name}", ""]
    if dry:
        md += ["**Dry run** (DEVICE_CHECK_DRY_RUN=1): the CPU adapter at tiny shapes, PyTorch on the CPU. "
               "These figures only show that every step works.", ""]
    md += [f"- Pack: {version}; budget {budget} s.",
           f"- nvidia-smi: {smi}" if smi else "- nvidia-smi: not run",
           "- Adapters: " + ("; ".join(f"{a['name']} ({a['device_type']})" for a in adapters) or "none"), ""]
    if os.path.exists(os.path.join(out, "no-gpu.txt")):
        md += ["**Stopped: no GPU adapter** (exit 3). no-gpu.txt says what was found and where the "
               "Vulkan driver was looked for.", ""]
    md += ["## The update (`pcr-gpu bench update`)", ""] + update_table(rows, iters, warmup) + [""]
    md += ["## Where the time goes (`bench update --profile`)", ""] + profiles(rows) + [""]
    md += ["## Tests on the GPU (shader bounds checks on)", ""] + tests(out) + [""]
    md += ["## Training: cartpole-swingup, pcr, pixels", ""] + training(out) + [""]
    md += ["## Steps", "", "| step | status | seconds |", "|---|---|---|"]
    md += [f"| {s['step']} | {s['status']} | {s['seconds']} |" for s in steps]
    tmp = os.path.join(out, ".summary.md.part")
    with open(tmp, "w") as f:
        f.write("\n".join(md) + "\n")
    os.replace(tmp, os.path.join(out, "summary.md"))


if __name__ == "__main__":
    main()
