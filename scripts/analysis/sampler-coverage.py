"""How near the test poses a pose sampler brings the trained-on cameras, before anything is
rendered or trained (numpy): `synth coverage`'s oracle (the nearest trained-on camera by
max(cm, deg), synth/src/coverage.rs) for RAP's perturbation and for interpolation between pairs
of nearby training cameras (slerp / lerp at a uniform t, then a small RAP-style noise).

    synth cameras --scene S --split train --out train.json
    synth cameras --scene S --split test --out test.json
    python3 scripts/analysis/sampler-coverage.py train.json test.json [VIEWS] [SEEDS]

VIEWS synthetic poses per sampler (default 1600, the pipeline's), each sampler drawn SEEDS
times (default 3) to show the draw's own spread. RAP here is synth/src/perturb.rs redrawn with
numpy's generator, so its numbers match `synth coverage --shards` only to within that spread.
Used in BENCHMARKS.md, trainer, "Session 34"."""
import json
import sys

import numpy as np

# RAP's 7-Scenes ranges (synth/src/perturb.rs PerturbConfig::SEVEN_SCENES).
RAP_TRANS_M, RAP_ROT_DEG, RAP_D_MAX_M = 0.2, 10.0, 0.2


def load(path):
    cams = json.load(open(path))
    return np.array([c["c2w"] for c in cams]), np.array([c["name"].split("/")[0] for c in cams])


def rot_angle_deg(ra, rb):
    c = (np.einsum("...ij,...ij->...", ra, rb) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def oracle(cams, test):
    """Median (cm, deg, radius) of the nearest of `cams` to each test pose, as synth coverage."""
    rot, t = cams[:, :3, :3], cams[:, :3, 3]
    rows = []
    for q in test:
        dt = np.linalg.norm(t - q[:3, 3], axis=1) * 100.0
        dr = rot_angle_deg(rot, q[None, :3, :3])
        radius = np.maximum(dt, dr)
        i = radius.argmin()
        rows.append((dt[i], dr[i], radius[i]))
    return np.median(np.array(rows), axis=0)


def euler_xyz(deg):
    a, b, c = np.radians(deg)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rx @ ry @ rz


def slerp(ra, rb, s):
    m = ra.T @ rb
    angle = np.arccos(np.clip((np.trace(m) - 1.0) / 2.0, -1.0, 1.0))
    if angle < 1e-9:
        return ra
    w = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / (2.0 * np.sin(angle))
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    a = s * angle
    return ra @ (np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * k @ k)


def noisy(c2w, trans, rot, rng):
    out = c2w.copy()
    out[:3, :3] = out[:3, :3] @ euler_xyz(rng.uniform(-rot, rot, 3))
    out[:3, 3] = out[:3, 3] + rng.uniform(-trans, trans, 3)
    return out


def rap(train, _seq, views, rng):
    lo, hi = train[:, :3, 3].min(0) - RAP_D_MAX_M, train[:, :3, 3].max(0) + RAP_D_MAX_M
    out = []
    for i in range(views):
        c = noisy(train[i % len(train)], RAP_TRANS_M, RAP_ROT_DEG, rng)
        c[:3, 3] = np.clip(c[:3, 3], lo, hi)
        out.append(c)
    return np.array(out)


def interpolation(radius_cm, max_deg, trans, rot, other_sequence):
    """Pose i: training pose a = i mod n and a partner b drawn among the training poses within
    radius_cm and max_deg of it (of another sequence if other_sequence), at t ~ U(0, 1).
    No clamp as RAP's: a blend of two training centres lies inside their box, and the noise
    (at most 10 cm here) stays within RAP's 20 cm padding of it."""

    def sample(train, seq, views, rng):
        t, r = train[:, :3, 3], train[:, :3, :3]
        out = []
        for i in range(views):
            a = i % len(train)
            near = (np.linalg.norm(t - t[a], axis=1) * 100.0 < radius_cm) & (rot_angle_deg(r, r[a][None]) < max_deg)
            near &= (seq != seq[a]) if other_sequence else (np.arange(len(train)) != a)
            c = train[a].copy()
            partners = np.nonzero(near)[0]
            if len(partners):
                b, s = rng.choice(partners), rng.uniform(0.0, 1.0)
                c[:3, :3], c[:3, 3] = slerp(r[a], r[b], s), (1.0 - s) * t[a] + s * t[b]
            out.append(noisy(c, trans, rot, rng))
        return np.array(out)

    return sample


SAMPLERS = [
    ("RAP +-0.2 m, +-10 deg", rap),
    ("interpolate, other path within 40 cm / 30 deg, +-5 cm, +-3 deg", interpolation(40, 30, 0.05, 3, True)),
    ("interpolate, other path within 60 cm / 45 deg, +-5 cm, +-3 deg", interpolation(60, 45, 0.05, 3, True)),
    ("interpolate, other path within 60 cm / 45 deg, +-10 cm, +-5 deg", interpolation(60, 45, 0.10, 5, True)),
    ("interpolate, any camera within 60 cm / 45 deg, +-5 cm, +-3 deg", interpolation(60, 45, 0.05, 3, False)),
    ("interpolate, other path within 100 cm / 60 deg, +-10 cm, +-5 deg", interpolation(100, 60, 0.10, 5, True)),
]


def main(train_json, test_json, views, seeds):
    train, seq = load(train_json)
    test, _ = load(test_json)
    print(f"{len(train)} training cameras, {len(test)} test poses, {views} views per sampler, {seeds} draws\n")
    print("| sampler | oracle cm / deg (mean of draws) | median radius: each draw |")
    print("|---|---|---|")
    t_cm, r_deg, radius = oracle(train, test)
    print(f"| real training frames alone | {t_cm:.2f} / {r_deg:.2f} | {radius:.2f} |")
    for name, sampler in SAMPLERS:
        draws = [oracle(np.concatenate([train, sampler(train, seq, views, np.random.default_rng(s))]), test) for s in range(seeds)]
        mean = np.mean(draws, axis=0)
        print(f"| {name} | {mean[0]:.2f} / {mean[1]:.2f} | {', '.join(f'{d[2]:.2f}' for d in draws)} |")


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 1600, int(sys.argv[4]) if len(sys.argv) > 4 else 3)
