"""Classical two-sample tests on the final scores of run directories, beside `pcr-gpu report`'s
bootstrap statistics: for each pair of variants, the mean difference with Welch's unequal-variance
t interval and p, and the exact Mann-Whitney (rank) test's one-sided p. With three runs a side a
bootstrap never leaves the scores' range, so these show what the same runs allow without that.
The numbers in docs/results.md's three-seed reading come from this script.

Usage: .venv-rliable/bin/python benches/pair_tests.py ROOT [STEP]
  ROOT: a sweep root laid out TASK/VARIANT-OBS/seedN/metrics.jsonl (docs/results/evidence-runs);
  STEP: the env step of the final evaluation (100000). Needs SciPy (scripts/rliable-venv has it).
"""
import glob
import itertools
import json
import os
import statistics
import sys

from scipy import stats


def finals(root, step):
    """{(task, variant): [final mean_return by seed]}, from each run's evaluation at `step`."""
    out = {}
    for m in sorted(glob.glob(os.path.join(root, "*", "*", "seed*", "metrics.jsonl"))):
        run = os.path.dirname(m)
        task = os.path.basename(os.path.dirname(os.path.dirname(run)))
        variant = os.path.basename(os.path.dirname(run)).rsplit("-", 1)[0]
        evals = [json.loads(line) for line in open(m)]
        at = [e["mean_return"] for e in evals if e.get("kind") == "eval" and e["env_step"] == step]
        if at:
            out.setdefault((task, variant), []).append(at[-1])
    return out


def main():
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    root = sys.argv[1]
    step = int(sys.argv[2]) if len(sys.argv) == 3 else 100000
    scores = finals(root, step)
    if not scores:
        sys.exit(f"pair_tests: no run under {root} has an evaluation at env step {step}")
    print("| task | X vs Y | n | mean X - Y | Welch 95% CI | Welch p | rank test one-sided p (X > Y) | pairs X > Y |")
    print("|---|---|---|---:|---|---:|---:|---:|")
    for (task, a), (task_b, b) in itertools.combinations(sorted(scores), 2):
        x, y = scores[(task, a)], scores[(task_b, b)]
        if task != task_b or len(x) < 2 or len(y) < 2:
            continue
        if statistics.mean(x) < statistics.mean(y):
            (a, x), (b, y) = (b, y), (a, x)
        w = stats.ttest_ind(x, y, equal_var=False)
        ci = w.confidence_interval(0.95)
        rank = stats.mannwhitneyu(x, y, alternative="greater", method="exact")
        wins = sum(xi > yi for xi in x for yi in y)
        d = statistics.mean(x) - statistics.mean(y)
        print(
            f"| {task} | {a} vs {b} | {len(x)}, {len(y)} | {d:.1f} | [{ci.low:.1f}, {ci.high:.1f}] "
            f"| {w.pvalue:.3f} | {rank.pvalue:.3f} | {wins} of {len(x) * len(y)} |"
        )


if __name__ == "__main__":
    main()
