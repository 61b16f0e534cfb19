"""Mean ± std over seeds of eval success at given env-step marks, from learning_speed curves.csv."""
import csv, sys
import numpy as np
marks = [204800, 409600, 921600, 1433600, 1945600, 2457600]
print("| run | " + " | ".join(f"{m/1e6:.2f} M" for m in marks) + " |")
print("|---" * (len(marks) + 1) + "|")
for label, path in (a.split("=", 1) for a in sys.argv[1:]):
    rows = list(csv.DictReader(open(path)))
    cells = []
    for m in marks:
        near = [int(r["env_steps"]) for r in rows if m - 110000 < int(r["env_steps"]) <= m]
        at = max(near) if near else None
        s = [float(r["success"]) for r in rows if int(r["env_steps"]) == at]
        cells.append(f"{np.mean(s):.3f} ± {np.std(s):.3f}" if s else "—")
    print(f"| {label} | " + " | ".join(cells) + " |")
