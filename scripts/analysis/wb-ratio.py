"""Per sequence and channel, the gain that takes one procedural scene's colour frames to
another's made with the same seed (numpy + pillow): the median over pixels of the linear
(gamma 2.2 undone) ratio A / B, averaged over every 10th frame, with its spread over frames.
Pixels near black or white in either image are left out (clipped or noise-dominated).

    python3 scripts/analysis/wb-ratio.py DEFAULT_SCENE CONTROL_SCENE

Used for the `--white-balance-spread 0` control (BENCHMARKS.md, trainer, "Session 33")."""
import glob, os, sys

import numpy as np
from PIL import Image

GAMMA = 2.2          # synth's SensorConfig default display gamma
LO, HI = 0.05, 0.95  # usable 8-bit range, as a share of 255
EVERY = 10           # frames sampled per sequence


def main(a_dir, b_dir):
    seqs = sorted(glob.glob(os.path.join(a_dir, "seq-*")))
    if not seqs:
        sys.exit(f"wb-ratio: no seq-* folders in {a_dir}")
    for seq in seqs:
        rows = []
        for fa in sorted(glob.glob(os.path.join(seq, "*.color.png")))[::EVERY]:
            fb = os.path.join(b_dir, os.path.relpath(fa, a_dir))
            a = np.asarray(Image.open(fa).convert("RGB"), dtype=np.float64) / 255
            b = np.asarray(Image.open(fb).convert("RGB"), dtype=np.float64) / 255
            ok = (a > LO) & (b > LO) & (a < HI) & (b < HI)
            rows.append([np.median((a[..., c][ok[..., c]] / b[..., c][ok[..., c]]) ** GAMMA) for c in range(3)])
        r = np.array(rows)
        print(os.path.basename(seq), "R G B", " ".join(f"{x:.4f}" for x in r.mean(0)),
              "| spread over frames", " ".join(f"{x:.4f}" for x in r.std(0)))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
