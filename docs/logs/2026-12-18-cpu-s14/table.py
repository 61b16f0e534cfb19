"""Mean ± std over seeds of eval success at env-step marks, and the area under the mean curve,
from learning_speed.py curves.csv files (rows: variant, method, seed, eval, wall_s, env_steps,
success).

    python table.py --marks 0.15,0.3,0.45,0.6 --auc 0.6 A/curves.csv B/curves.csv

One row per (variant, method). A mark takes each seed's last eval at or before it ("—" when a
seed stopped more than one chunk short). AUC: the mean curve (step-wise constant from each eval
on) integrated over [0, E] and divided by E (E in M env steps)."""
import argparse
import collections
import csv

import numpy as np

parser = argparse.ArgumentParser()
parser.add_argument("csv", nargs="+")
parser.add_argument("--marks", required=True, help="comma list, M env steps")
parser.add_argument("--auc", type=float, required=True, help="E, M env steps")
args = parser.parse_args()
marks = [float(m) * 1e6 for m in args.marks.split(",")]
end = args.auc * 1e6

runs = collections.defaultdict(lambda: collections.defaultdict(dict))
for path in args.csv:
    for row in csv.DictReader(open(path)):
        runs[(row["variant"], row["method"])][row["seed"]][int(row["env_steps"])] = float(
            row["success"])

print("| variant | method | " + " | ".join(f"{m / 1e6:.2f} M" for m in marks)
      + f" | AUC {args.auc:g} M |")
print("|---|---|" + "---|" * (len(marks) + 1))
for (variant, method), seeds in runs.items():
    steps = sorted(next(iter(seeds.values())))
    chunk = min(np.diff(steps)) if len(steps) > 1 else 0
    cells = []
    for m in marks:
        vals = [c[max(k for k in c if k <= m)] for c in seeds.values() if max(c) >= m - chunk]
        cells.append(f"{np.mean(vals):.3f} ± {np.std(vals):.3f}"
                     if len(vals) == len(seeds) else "—")
    grid = sorted(set().union(*seeds.values()))
    if min(max(c) for c in seeds.values()) < end - chunk:
        auc = "—"
    else:
        xs = [x for x in grid if x < end] + [end]
        mean = [np.mean([c[max(k for k in c if k <= x)] for c in seeds.values()]) for x in xs]
        auc = f"{sum(v * (b - a) for v, a, b in zip(mean, xs, xs[1:])) / end:.3f}"
    print(f"| {variant} | `{method}` | " + " | ".join(cells) + f" | {auc} |")
