#!/usr/bin/env python3
"""GRLoc's 20- and 30-epoch seeds in runs/nowb/ablate-{20,30}ep against every other row, this
machine's and the earlier machine's (sessions 39-47, runs/nowb-b, whose tables are not here: their
per-seed medians are copied below from BENCHMARKS.md). The two machines train different networks
from the same fit, so they are compared by their means (README, the ablation table).
Usage: python3 scripts/analysis/cross-machine.py [RUNS] (from anywhere; RUNS: the folder holding
ablate-20ep and ablate-30ep, default runs/nowb; BENCHMARKS.md sessions 49-54)."""
import importlib.util, json, os, statistics as st, sys
here = os.path.dirname(os.path.abspath(__file__))
root = os.path.dirname(os.path.dirname(here))
# perm_p and fmt_p: the same exact permutation test as the ablation tables.
spec = importlib.util.spec_from_file_location("a", os.path.join(here, "ablation-seeds.py"))
a = importlib.util.module_from_spec(spec); spec.loader.exec_module(a)
old = {  # sessions 39-47's machine, per seed (cm, deg), BENCHMARKS.md sessions 43-47
 "GRLoc 10ep (old)": [(42.87,12.53),(52.26,8.03),(59.70,9.21),(60.77,8.95),(43.09,7.84),(44.99,9.41),(49.97,9.19),(56.21,8.30)],
 "APR 10ep (old)": None,
 "APR 20ep (old)": [(55.24,8.99),(52.42,8.57),(55.11,8.64),(58.09,7.51)],
 "W/o ray 20ep (old)": [(42.26,8.89),(48.87,7.87),(43.66,6.43),(40.35,7.82)],
 "APR 30ep (old)": [(44.70,7.33),(47.21,7.00)],
}
old = {k: v for k, v in old.items() if v}
runs = sys.argv[1] if len(sys.argv) > 1 else os.path.join(root, "runs/nowb")
new = {}
for ep in (20, 30):
    f = os.path.join(runs, f"ablate-{ep}ep/ablation.json")
    if not os.path.exists(f): continue
    for r in json.load(open(f))["rows"]:
        new.setdefault(f"{r['label']} {ep}ep (new)", []).append((r["median_t_cm"], r["median_r_deg"], r["seed"], r["train_seconds"]))
for k, v in new.items():
    print(k, [(s, round(t, 2), round(r, 2), round(sec)) for t, r, s, sec in v])
allrows = {**new, **old}
def m(v, i): return st.mean(x[i] for x in v)
print("| row | seeds | mean cm / deg |"); print("|---|---|---|")
for k, v in allrows.items(): print(f"| {k} | {len(v)} | {m(v,0):.2f} / {m(v,1):.2f} |")
both = lambda name: new.get(name + " (new)", []) + old.get(name + " (old)", [])
for base in ("GRLoc 20ep", "GRLoc 30ep"):
    g = new.get(base + " (new)")
    if not g: continue
    print(f"\n| {base} (new, {len(g)}) against | seeds | GRLoc / row cm / deg (95 % bootstrap) | perm p cm / deg |"); print("|---|---|---|---|")
    cands = dict(allrows)
    for n in ("APR 20ep", "APR 30ep"):
        if new.get(n + " (new)") and old.get(n + " (old)"): cands[n + " (both)"] = both(n)
    for k, v in cands.items():
        if k.startswith(base + " (new"): continue
        cols = [([x[i] for x in g], [x[i] for x in v]) for i in (0, 1)]  # (cm, deg)
        p = [a.fmt_p(a.perm_p(gi, vi)) for gi, vi in cols]
        q = [a.fmt_ratio(gi, vi) for gi, vi in cols]
        print(f"| {k} | {len(v)} | {q[0]} / {q[1]} | {p[0]} / {p[1]} |")
