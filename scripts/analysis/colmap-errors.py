"""Errors of poses.json files against the poses of a COLMAP images.txt, computed here apart
from the crates (COLMAP's world-to-camera q, t: centre C = -R^T t; rotation error the angle of
R_est^T R_gt). For poses without ground truth in them (`trainer localize`, `refine --queries`)
of images whose true poses a model holds (BENCHMARKS.md, "Localizing new photos").

    python3 scripts/analysis/colmap-errors.py SCENE/sparse/0/images.txt poses.json [refined.json ...]
"""
import json, math, sys

def quat_to_mat(w, x, y, z):
    n = math.sqrt(w*w + x*x + y*y + z*z); w, x, y, z = w/n, x/n, y/n, z/n
    return [[1-2*(y*y+z*z), 2*(x*y-w*z), 2*(x*z+w*y)],
            [2*(x*y+w*z), 1-2*(x*x+z*z), 2*(y*z-w*x)],
            [2*(x*z-w*y), 2*(y*z+w*x), 1-2*(x*x+y*y)]]

gt = {}
lines = [l for l in open(sys.argv[1]) if not l.startswith('#')]
for l in lines:
    t = l.split()
    if len(t) == 10:
        r = quat_to_mat(*map(float, t[1:5])); tr = list(map(float, t[5:8]))
        rt = [[r[j][i] for j in range(3)] for i in range(3)]  # c2w rotation = R^T
        c = [-sum(rt[i][k]*tr[k] for k in range(3)) for i in range(3)]
        gt[t[9]] = (rt, c)
for path in sys.argv[2:]:
    ps = json.load(open(path))['poses']
    te, re_ = [], []
    for p in ps:
        m = p['c2w']; rg, cg = gt[p['name']]
        assert 'gt_c2w' not in p or p['gt_c2w'] is None, "a query pose carries ground truth"
        c = [m[i][3] for i in range(3)]
        te.append(100*math.dist(c, cg))
        tr = sum(m[i][k]*rg[i][k] for i in range(3) for k in range(3))  # trace(R_est^T R_gt)
        re_.append(math.degrees(math.acos(max(-1, min(1, (tr-1)/2)))))
    med = lambda v: sorted(v)[len(v)//2] if len(v) % 2 else sum(sorted(v)[len(v)//2-1:len(v)//2+1])/2
    within = sum(1 for a, b in zip(te, re_) if a < 5 and b < 5) / len(te)
    print(f"{path}: {len(te)} poses, median {med(te):.2f} cm / {med(re_):.3f} deg, {100*within:.0f} % within 5 cm / 5 deg")
