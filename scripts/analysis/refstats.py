"""Before/after refine (stdlib only): how many poses end below 5 cm, how many of the starts
within 100 cm / 20 deg they include, and how many end worse than they started.

    python3 scripts/analysis/refstats.py poses.json refined.json"""
import json, sys
a = {p["name"]: p for p in json.load(open(sys.argv[1]))["poses"]}
b = {p["name"]: p for p in json.load(open(sys.argv[2]))["poses"]}
n = len(b); ok = [k for k in b if b[k]["t_err_cm"] < 5]
near = [k for k in a if a[k]["t_err_cm"] < 100 and a[k]["r_err_deg"] < 20]
worse = [k for k in b if b[k]["t_err_cm"] > a[k]["t_err_cm"] + 1e-6]
print(f"{len(ok)}/{n} refined < 5 cm; starts within 100 cm / 20 deg: {len(near)}, of them refined {sum(1 for k in near if k in ok)}; refined beyond: {sum(1 for k in ok if k not in near)}; worse than start: {len(worse)}")
