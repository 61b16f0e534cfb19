"""Area under the mean eval-success curve over env steps [0, END], normalised by END."""
import csv, sys
import numpy as np
END = float(sys.argv[1])
for label, path in (a.split("=", 1) for a in sys.argv[2:]):
    rows = list(csv.DictReader(open(path)))
    steps = sorted({int(r["env_steps"]) for r in rows})
    mean = [np.mean([float(r["success"]) for r in rows if int(r["env_steps"]) == s]) for s in steps]
    x = np.array(steps, float); y = np.array(mean)
    keep = x <= END
    x, y = x[keep], y[keep]
    print(f"{label}: AUC/steps over [0, {END/1e6:.2f} M] = {np.trapezoid(y, x) / END:.3f} (last eval at {x[-1]/1e6:.2f} M)")
