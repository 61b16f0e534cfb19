"""Mean ± std over seeds of eval success at env-step marks, from learning_speed.py curves.csv files:
python table.py LABEL=CSV ... (the last eval at or before each mark)."""
import collections, csv, sys
import numpy as np
MARKS = [204800, 409600, 921600, 1433600, 1945600, 2457600, 2867200, 3276800, 3686400, 4096000]
print("| run | " + " | ".join(f"{m / 1e6:.2f} M" for m in MARKS) + " |")
for label, path in (a.split("=", 1) for a in sys.argv[1:]):
    curves = collections.defaultdict(dict)
    for r in csv.DictReader(open(path)):
        curves[r["seed"]][int(r["env_steps"])] = float(r["success"])
    cells = []
    for m in MARKS:
        vals = [c[max(k for k in c if k <= m)] for c in curves.values() if max(c) >= m - 102400]
        cells.append(f"{np.mean(vals):.3f} ± {np.std(vals):.3f}" if vals else "—")
    print(f"| {label} | " + " | ".join(cells) + " |")
