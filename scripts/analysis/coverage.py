"""How well a scene's training cameras cover its test cameras (stdlib only).

    synth cameras --scene S --split train --out train.json
    synth cameras --scene S --split test --out test.json
    python3 scripts/analysis/coverage.py train.json test.json

Per test camera: the nearest training centre and its rotation, the nearest rotation, the
nearest centre among training cameras within ANGLE degrees, and session 11's "nearest in cm +
3x deg"; medians over the split (the last lines split off frames 83-99 of a 100-frame test
sequence, the procedural room's far stretch; BENCHMARKS.md, sessions 11-12)."""
import json, math, sys
def load(p):
    return [(r.get("name"), r["c2w"]) for r in json.load(open(p))]
def angle(a, b):
    tr = sum(a[i][j] * b[i][j] for i in range(3) for j in range(3))
    return math.degrees(math.acos(max(-1.0, min(1.0, (tr - 1) / 2))))
def centre_cm(a, b):
    return 100 * math.sqrt(sum((a[i][3] - b[i][3]) ** 2 for i in range(3)))
def med(xs):
    xs = sorted(xs); n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])
train, test = load(sys.argv[1]), load(sys.argv[2])
rows = []
for name, m in test:
    best = min(train, key=lambda t: centre_cm(m, t[1]))
    minang = min(angle(m, t[1]) for t in train)
    rows.append((name, centre_cm(m, best[1]), angle(m, best[1]), minang))
print(f"test {len(test)} train {len(train)}: nearest centre median {med([r[1] for r in rows]):.1f} cm, "
      f"its rotation {med([r[2] for r in rows]):.1f} deg, nearest rotation {med([r[3] for r in rows]):.1f} deg")
far = [r for r in rows if r[1] > 100]
print(f"  {len(far)} test frames > 100 cm from every training centre; 90th pct {sorted(r[1] for r in rows)[int(0.9*len(rows))]:.1f} cm")
# A camera "sees the same" only when both centre and direction are close: per test frame the
# nearest training centre among those within ANGLE degrees of its rotation.
ANGLE = 20.0
near = []
for name, m in test:
    ds = [centre_cm(m, t[1]) for t in train if angle(m, t[1]) < ANGLE]
    near.append(min(ds) if ds else float("inf"))
# The procedural room's far stretch: frames 83 on of its 100-frame test sequence.
FAR_FROM = 83
split = len(test) > FAR_FROM
print(f"  nearest centre among training cameras within {ANGLE:.0f} deg: median {med(near):.1f} cm"
      + (f", first {FAR_FROM} {med(near[:FAR_FROM]):.1f} cm, from {FAR_FROM} on {med(near[FAR_FROM:]):.1f} cm" if split else "")
      + f"; none within {ANGLE:.0f} deg: {sum(1 for x in near if x == float('inf'))}")
# Session 11's measure: the training camera nearest in cm + 3 x deg, its cm and deg.
cs, ds = [], []
for name, m in test:
    d, a = min(((centre_cm(m, t[1]), angle(m, t[1])) for t in train), key=lambda x: x[0] + 3 * x[1])
    cs.append(d); ds.append(a)
print(f"  nearest in cm + 3 deg: median {med(cs):.1f} cm / {med(ds):.1f} deg"
      + (f"; first {FAR_FROM} {med(cs[:FAR_FROM]):.1f} / {med(ds[:FAR_FROM]):.1f}, from {FAR_FROM} on {med(cs[FAR_FROM:]):.1f} / {med(ds[FAR_FROM:]):.1f}" if split else ""))
