"""Markdown tables comparing run directories (pcr-gpu's and benches/rad_reference.py's, which write
the same metrics.jsonl): the evaluation mean return at each evaluation step, the mean return of the
training episodes that ended since the previous evaluation, and the critic's min(Q1, Q2) at the
first state of each evaluation episode beside the discounted return that episode obtained (both
averaged over the episodes).

Usage: python3 benches/compare_runs.py NAME=DIR [NAME=DIR ...]
"""
import json
import sys


def train_means(d, steps):
    """Mean training-episode return in (previous step, step] for each step."""
    eps = [json.loads(line) for line in open(f"{d}/metrics.jsonl")]
    eps = [(m["env_step"], m["episode_return"]) for m in eps if m.get("kind") == "train"]
    out, lo = {}, 0
    for s in steps:
        v = [r for e, r in eps if lo < e <= s]
        if v:
            out[s] = sum(v) / len(v)
        lo = s
    return out


def evals(d):
    out = {}
    for line in open(f"{d}/metrics.jsonl"):
        m = json.loads(line)
        if m.get("kind") == "eval":
            q, g = m.get("q_start"), m.get("disc_return")
            out[m["env_step"]] = (m["mean_return"],
                                  sum(q) / len(q) if q else None,
                                  sum(g) / len(g) if g else None)
    return out


def main():
    runs = [a.split("=", 1) for a in sys.argv[1:]]
    if not runs or any(len(r) != 2 for r in runs):
        sys.exit(__doc__)
    data = {n: evals(d) for n, d in runs}
    steps = sorted({s for e in data.values() for s in e})
    fmt = lambda x: "" if x is None else f"{x:.1f}"  # noqa: E731
    names = [n for n, _ in runs]
    print("| env steps | " + " | ".join(names) + " |")
    print("|---:|" + "---:|" * len(names))
    for s in steps:
        print(f"| {s} | " + " | ".join(fmt(data[n].get(s, (None,))[0]) for n in names) + " |")
    print()
    train = {n: train_means(d, steps) for n, d in runs}
    print("| env steps | " + " | ".join(f"{n} training episodes" for n in names) + " |")
    print("|---:|" + "---:|" * len(names))
    for s in steps:
        print(f"| {s} | " + " | ".join(fmt(train[n].get(s)) for n in names) + " |")
    print()
    print("| env steps | " + " | ".join(f"{n} Q / G" for n in names) + " |")
    print("|---:|" + "---:|" * len(names))
    for s in steps:
        cells = []
        for n in names:
            _, q, g = data[n].get(s, (None, None, None))
            cells.append("" if q is None else f"{q:.1f} / {g:.1f}")
        print(f"| {s} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
