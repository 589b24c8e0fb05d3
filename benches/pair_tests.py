"""Classical two-sample tests on the final scores of a `pcr-gpu report`, beside its bootstrap
statistics: for each pair of variants on a task, the mean difference with Welch's unequal-variance
t interval and p, and the exact Mann-Whitney (rank) test's one-sided p. With three runs a side a
bootstrap never leaves the scores' range, so these show what the same runs allow without that.
The finals are the report's own (its stats.json), so both judge the same scores. The numbers in
docs/results.md's three-seed reading come from this script.

Usage: .venv-rliable/bin/python benches/pair_tests.py STATS_JSON
  STATS_JSON: a report's stats.json (docs/results/three-seeds/stats.json). Needs SciPy
  (scripts/rliable-venv has it).
"""
import itertools
import json
import statistics
import sys

from scipy import stats


def finals(path):
    """{(obs, env step, task, variant): [final mean_return by seed]}, as the report chose them."""
    out = {}
    for step in json.load(open(path))["steps"]:
        for g in step["groups"]:
            key = (step["obs"], step["target"], g["task"], g["variant"])
            out[key] = [r["mean_return"] for r in g["runs"]]
    return out


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    try:
        scores = finals(sys.argv[1])
    except (OSError, ValueError, KeyError) as e:
        sys.exit(f"pair_tests: cannot read {sys.argv[1]} as a report's stats.json ({e!r}); "
                 "make one with pcr-gpu report")
    print("| obs | env step | task | X vs Y | n | mean X - Y | Welch 95% CI | Welch p "
          "| rank test one-sided p (X > Y) | pairs X > Y |")
    print("|---|---:|---|---|---|---:|---|---:|---:|---:|")
    for ka, kb in itertools.combinations(sorted(scores), 2):
        (x, a), (y, b) = (scores[ka], ka[3]), (scores[kb], kb[3])
        if ka[:3] != kb[:3] or len(x) < 2 or len(y) < 2:
            continue
        if statistics.mean(x) < statistics.mean(y):
            (a, x), (b, y) = (b, y), (a, x)
        w = stats.ttest_ind(x, y, equal_var=False)
        ci = w.confidence_interval(0.95)
        rank = stats.mannwhitneyu(x, y, alternative="greater", method="exact")
        wins = sum(xi > yi for xi in x for yi in y)
        d = statistics.mean(x) - statistics.mean(y)
        obs, step, task = ka[:3]
        print(
            f"| {obs} | {step} | {task} | {a} vs {b} | {len(x)}, {len(y)} | {d:.1f} "
            f"| [{ci.low:.1f}, {ci.high:.1f}] | {w.pvalue:.3f} | {rank.pvalue:.3f} | {wins} of {len(x) * len(y)} |"
        )


if __name__ == "__main__":
    main()
