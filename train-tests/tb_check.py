"""Reads a run's TensorBoard events with TensorBoard's own EventAccumulator and checks that every
scalar equals metrics.jsonl's, at the line's env step, once: `python tb_check.py RUN_DIR`.

The mapping is written out again here, independently of src/tensorboard.rs: a number field F of a
line of kind K is the tag K/F (steps_per_s is perf/steps_per_s); a list of numbers is K/F/mean,
K/F/min and K/F/max; null is NaN. Values are float32 in the event file.
"""
import json
import math
import sys
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing import event_accumulator as ea


def expected(run):
    want = {}
    for line in (run / "metrics.jsonl").read_text().splitlines():
        m = json.loads(line)
        kind, step = m["kind"], m["env_step"]
        for f, v in m.items():
            if f in ("kind", "env_step"):
                continue
            if isinstance(v, list):
                xs = [math.nan if x is None else float(x) for x in v]
                for suffix, x in (("mean", sum(xs) / len(xs)), ("min", min(xs)), ("max", max(xs))):
                    want.setdefault(f"{kind}/{f}/{suffix}", []).append((step, x))
            elif v is None or isinstance(v, (int, float)):
                tag = "perf/steps_per_s" if f == "steps_per_s" else f"{kind}/{f}"
                want.setdefault(tag, []).append((step, math.nan if v is None else float(v)))
    return want


def main():
    run = Path(sys.argv[1])
    files = sorted((run / "tb").glob("events.out.tfevents.*"))
    assert len(files) == 1, f"one event file expected, found {files}"
    acc = ea.EventAccumulator(str(run / "tb"), size_guidance={ea.SCALARS: 0})
    acc.Reload()
    want = expected(run)
    got_tags = set(acc.Tags()["scalars"])
    assert got_tags == set(want), f"tags differ: {sorted(got_tags ^ set(want))}"
    n = 0
    for tag, pts in want.items():
        got = [(e.step, e.value) for e in acc.Scalars(tag)]
        steps = [s for s, _ in got]
        assert len(set(steps)) == len(steps), f"{tag}: a step twice"
        assert len(got) == len(pts), f"{tag}: {len(got)} events, metrics.jsonl has {len(pts)}"
        for (gs, gv), (ws, wv) in zip(got, pts):
            w32 = np.float32(wv)
            same = (math.isnan(gv) and math.isnan(w32)) or np.float32(gv) == w32
            assert gs == ws and same, f"{tag}: ({gs}, {gv}) != ({ws}, {w32})"
            n += 1
    print(f"tb_check: {n} scalars in {len(want)} tags equal metrics.jsonl")


if __name__ == "__main__":
    main()
