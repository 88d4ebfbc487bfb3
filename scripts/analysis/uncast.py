"""Copy a shard folder with its real photos' channels scaled by fixed gains (numpy, pillow).

    python3 scripts/analysis/uncast.py at-test at-test-uncast 0.97 1.00 0.99   # gains from cast.py
    trainer eval-shards --checkpoint runs/grloc --shards at-test-uncast --domain real --out uncast.json

Asks whether a network's error on the photos is their colour cast: the photos with the cast
undone should score as the renders do if it is. Synthetic samples and every other member are
copied unchanged; the manifest's byte counts and sha256 are rewritten for the changed shards.
Shards are written to a temporary name, then renamed, and DST must not exist."""
import hashlib, io, json, os, sys, tarfile
from pathlib import Path

import numpy as np
from PIL import Image


def scaled_png(data, gains):
    rgb = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=np.float64)
    out = np.clip(np.rint(rgb * gains), 0, 255).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(out, "RGB").save(buf, format="PNG")
    return buf.getvalue()


def copy_shard(src, dst, gains):
    tmp = dst.with_name(dst.name + ".tmp")
    with tarfile.open(src) as tin, tarfile.open(tmp, "w", format=tarfile.USTAR_FORMAT) as tout:
        members = tin.getmembers()
        domains = {m.name[: -len(".json")]: json.load(tin.extractfile(m))["domain"]
                   for m in members if m.name.endswith(".json")}
        for m in members:
            data = tin.extractfile(m).read()
            key = m.name.split(".", 1)[0]
            if m.name.endswith(".rgb.png") and domains.get(key) == "real":
                data = scaled_png(data, gains)
            info = tarfile.TarInfo(m.name)
            info.size, info.mtime, info.mode = len(data), m.mtime, m.mode
            tout.addfile(info, io.BytesIO(data))
    os.replace(tmp, dst)
    return dst.stat().st_size, hashlib.sha256(dst.read_bytes()).hexdigest()


def main():
    if len(sys.argv) != 6:
        sys.exit("usage: uncast.py SRC DST GAIN_R GAIN_G GAIN_B")
    src, dst = Path(sys.argv[1]), Path(sys.argv[2])
    gains = np.array([float(g) for g in sys.argv[3:6]])
    if dst.exists():
        sys.exit(f"uncast.py: {dst} exists")
    manifest = json.loads((src / "manifest.json").read_text())
    dst.mkdir(parents=True)
    for entry in manifest["shards"]:
        entry["bytes"], entry["sha256"] = copy_shard(src / entry["file"], dst / entry["file"], gains)
    tmp = dst / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=2))
    os.replace(tmp, dst / "manifest.json")
    print(f"{dst}: {len(manifest['shards'])} shards, real photos scaled by {' '.join(map(str, gains))}")


if __name__ == "__main__":
    main()
