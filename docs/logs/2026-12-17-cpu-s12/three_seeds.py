import csv, collections, numpy as np, sys
marks = [204800, 409600, 921600, 1433600, 1945600, 2457600, 2867200]
def load(*paths):
    d = collections.defaultdict(dict)  # seed -> steps -> success
    for p in paths:
        for r in csv.DictReader(open(p)):
            d[r["seed"]][int(r["env_steps"])] = float(r["success"])
    return d
for label, paths in (("her", ["docs/logs/2026-12-17-cpu-s12/point_maze-her-gamma995-curves.csv", "docs/logs/2026-12-17-cpu-s12/point_maze-her-gamma995_s2-curves.csv"]),
                     ("rerl", ["docs/logs/2026-12-17-cpu-s12/point_maze-rerl-gamma995-curves.csv", "docs/logs/2026-12-17-cpu-s12/point_maze-rerl-gamma995_s2-curves.csv"])):
    d = load(*paths)
    cells = []
    for m in marks:
        vals = []
        for seed, curve in d.items():
            near = [k for k in curve if m - 110000 < k <= m]
            if near: vals.append(curve[max(near)])
        cells.append(f"{np.mean(vals):.3f} ± {np.std(vals):.3f} ({len(vals)})" if vals else "—")
    print(f"| `{label}` γ 0.995, 3 seeds | " + " | ".join(cells) + " |")
    s2 = d["2"]; last = max(s2); print(label, "seed 2 last", last, s2[last], sorted(d))
