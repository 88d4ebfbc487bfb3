"""The colour cast of a set's photos against the 3DGS renders at the same poses (numpy, pillow).

    synth render ... --around test --trans 0 --rot 0 --out at-test   # pipeline.sh: <run>/gap/at-test
    python3 scripts/analysis/cast.py at-test

Pairs each real sample with the synthetic one of the same `source` frame (KEY.json) and prints,
per channel, the median over pairs of photo mean / render mean, and its inverse: the gains that
would undo the photos' cast (`uncast.py`). The procedural scene gives each recording path its
own white balance (`white_balance_spread`), which the single 3DGS model averages away."""
import io, json, sys, tarfile
from pathlib import Path

import numpy as np
from PIL import Image


def samples(folder):
    """{(domain, source): mean RGB} over every shard of a folder."""
    out = {}
    for tar_path in sorted(Path(folder).glob("*.tar")):
        with tarfile.open(tar_path) as tar:
            members = {m.name: m for m in tar.getmembers()}
            for name, m in members.items():
                if not name.endswith(".json"):
                    continue
                key = name[: -len(".json")]
                meta = json.load(tar.extractfile(m))
                rgb = np.asarray(Image.open(io.BytesIO(tar.extractfile(members[key + ".rgb.png"]).read())).convert("RGB"), dtype=np.float64)
                out[(meta["domain"], meta["source"])] = rgb.reshape(-1, 3).mean(axis=0)
    return out


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: cast.py SHARD_FOLDER")
    means = samples(sys.argv[1])
    ratios = [means[("real", src)] / np.maximum(means[("synthetic", src)], 1e-6)
              for (dom, src) in means if dom == "real" and ("synthetic", src) in means]
    if not ratios:
        sys.exit(f"cast.py: {sys.argv[1]}: no real sample has a synthetic one of the same source frame")
    ratios = np.array(ratios)
    med = np.median(ratios, axis=0)
    print(f"pairs {len(ratios)}")
    print("photo/render mean ratio, median per channel (R G B): " + " ".join(f"{v:.4f}" for v in med))
    print("ratio spread (IQR) per channel: " + " ".join(f"{v:.4f}" for v in np.subtract(*np.percentile(ratios, [75, 25], axis=0))))
    print("undo gains: " + " ".join(f"{v:.4f}" for v in 1.0 / med))


if __name__ == "__main__":
    main()
