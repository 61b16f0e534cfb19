"""A markdown table of learning curves from learning_speed.py's curves.csv files: eval success
(mean ± std over seeds) at env-step marks, the area under the mean curve, and the env steps the
mean curve takes to reach a level.

    python experiments/bench/curves_table.py --marks 0.41,0.92 --auc 1.0 A/curves.csv B/curves.csv

One row per (variant, method), in the order first seen; `LABEL=path` files their rows under
LABEL instead of their variant (to join seeds run apart: `rerl=a/curves.csv rerl=b/curves.csv`).
Rows of curves.csv: variant, method, seed, eval, wall_s, env_steps, success.

- A mark takes each seed's last eval at or before it; "—" when a seed's curve ends more than one
  eval interval short of the mark.
- AUC = ∫ mean success d(env steps) over [0, E] / E. The mean curve is taken over the seeds at
  every env-step count any seed evaluated at (each seed's last eval holding until its next).
  `--auc-rule trapezoid` joins those points by straight lines (the tables of sessions 10–13);
  `step` holds each value until the next point (session 14's). "—" when a seed ends short of E.
- `--level L` adds the env steps at which the mean curve first reaches L ("—" if never).
"""

import argparse
import collections
import csv
import sys

import numpy as np

Curve = dict[int, float]  # env steps -> eval success, one seed


def load(paths: list[str]) -> dict[tuple[str, str], dict[str, Curve]]:
    """{(variant or LABEL, method): {seed: {env_steps: success}}}, rows in file order."""
    runs: dict[tuple[str, str], dict[str, Curve]] = collections.defaultdict(
        lambda: collections.defaultdict(dict))
    for arg in paths:
        label, _, path = arg.rpartition("=")
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                key = (label or row["variant"], row["method"])
                runs[key][row["seed"]][int(row["env_steps"])] = float(row["success"])
    return runs


def value_at(curve: Curve, steps: float) -> float:
    """The seed's last eval at or before `steps` (its first if none is)."""
    before = [k for k in curve if k <= steps]
    return curve[max(before)] if before else curve[min(curve)]


def interval(seeds: dict[str, Curve]) -> int:
    """The smallest gap between two evals of one seed (0 for a single eval)."""
    steps = [sorted(c) for c in seeds.values()]
    gaps = [b - a for s in steps for a, b in zip(s, s[1:], strict=False)]
    return min(gaps) if gaps else 0


def mean_curve(seeds: dict[str, Curve]) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, mean success over seeds) at every env-step count any seed evaluated at."""
    xs = np.array(sorted(set().union(*seeds.values())), float)
    if xs[0] != 0:
        raise ValueError(f"a curve starts at {xs[0]:.0f} env steps, not at the eval before "
                         "training (0)")
    return xs, np.array([np.mean([value_at(c, x) for c in seeds.values()]) for x in xs])


def area(xs: np.ndarray, ys: np.ndarray, end: float, rule: str) -> float:
    """∫_0^end of the curve through (xs, ys), divided by end (xs sorted, xs[0] = 0, end ≤ last
    point's reach)."""
    y_end = ys[xs <= end][-1] if rule == "step" else np.interp(end, xs, ys)
    keep = xs < end
    x = np.append(xs[keep], end)
    y = np.append(ys[keep], y_end)
    if rule == "step":
        return float(np.sum(y[:-1] * np.diff(x)) / end)
    return float(np.sum((y[:-1] + y[1:]) / 2 * np.diff(x)) / end)


def table(runs, marks: list[float], end: float | None, rule: str, level: float | None) -> str:
    head = ["variant", "method", *(f"{m / 1e6:.2f} M" for m in marks)]
    head += [f"AUC {end / 1e6:g} M"] if end else []
    head += [f"M steps to {level:g}"] if level is not None else []
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (variant, method), seeds in runs.items():
        slack = interval(seeds)
        reach = min(max(c) for c in seeds.values())
        cells = [variant, f"`{method}`"]
        for m in marks:
            vals = [value_at(c, m) for c in seeds.values()]
            cells.append(f"{np.mean(vals):.3f} ± {np.std(vals):.3f}" if reach >= m - slack
                         else "—")
        xs, ys = mean_curve(seeds)
        if end:
            cells.append(f"{area(xs, ys, end, rule):.3f}" if reach >= end - slack else "—")
        if level is not None:
            hit = xs[ys >= level]
            cells.append(f"{hit[0] / 1e6:.2f}" if hit.size else "—")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("csv", nargs="+", help="learning_speed.py curves.csv files, or LABEL=file")
    parser.add_argument("--marks", default="", help="comma list of env-step marks, in M")
    parser.add_argument("--auc", type=float, default=0.0, help="E in M env steps (0: no AUC)")
    parser.add_argument("--auc-rule", choices=("trapezoid", "step"), default="trapezoid")
    parser.add_argument("--level", type=float, default=None, help="success level to time")
    args = parser.parse_args(argv)
    try:
        marks = [float(m) * 1e6 for m in args.marks.split(",") if m.strip()]
        runs = load(args.csv)
        for seeds in runs.values():
            mean_curve(seeds)
    except (OSError, KeyError, ValueError) as e:
        print(f"curves_table: cannot read the curves ({type(e).__name__}: {e}); give "
              "learning_speed.py curves.csv files and --marks as numbers", file=sys.stderr)
        return 2
    if not runs:
        print("curves_table: the files hold no curve rows", file=sys.stderr)
        return 2
    print(table(runs, marks, args.auc * 1e6, args.auc_rule, args.level))
    return 0


if __name__ == "__main__":
    sys.exit(main())
