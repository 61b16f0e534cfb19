"""point_nd N = 2..6, rerl against her: mean ± std over seeds of eval success vs env steps,
one panel per N, from this folder's learning_speed.py curves (python plot_point_nd.py)."""
import collections
import csv
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

here = os.path.dirname(os.path.abspath(__file__))
curves = collections.defaultdict(lambda: collections.defaultdict(dict))
for method in ("her", "rerl"):
    for row in csv.DictReader(open(os.path.join(here, f"point_nd-{method}-curves.csv"))):
        curves[(row["variant"], method)][row["seed"]][int(row["env_steps"])] = float(
            row["success"])

variants = sorted({v for v, _ in curves})
fig, axes = plt.subplots(1, len(variants), figsize=(3.2 * len(variants), 3), sharey=True)
for ax, variant in zip(axes, variants):
    for method in ("her", "rerl"):
        seeds = curves[(variant, method)]
        steps = sorted(set.intersection(*(set(c) for c in seeds.values())))
        values = np.array([[c[s] for s in steps] for c in seeds.values()])
        x = np.array(steps) / 1e6
        ax.plot(x, values.mean(0), label=method, drawstyle="steps-post")
        ax.fill_between(x, values.mean(0) - values.std(0), values.mean(0) + values.std(0),
                        alpha=0.2, step="post")
    ax.set_title(f"point_nd N = {variant[1:]}")
    ax.set_xlabel("M env steps per seed")
axes[0].set_ylabel("eval success (3 seeds)")
axes[0].legend()
fig.tight_layout()
fig.savefig(os.path.join(here, "point_nd_rerl_vs_her.png"), dpi=110)
