#!/usr/bin/env bash
# The whole pipeline on the built-in procedural scene, into one run folder (default
# runs/procedural). Rerunning reuses what is done. Installs lavapipe (Mesa's CPU Vulkan driver)
# when no Vulkan driver is present.
#
# make the scene -> initial Gaussians from its depth -> synth fit (FIT_ITERS, default 300) ->
# synth render (real frames + RENDER_VIEWS perturbed views at 128x96, grid 16) -> trainer fit
# (GRLoc, TRAIN_EPOCHS) -> trainer eval (test split) -> refine (GRLoc_ref) -> result table.
# Times on 2 CPU cores with lavapipe are in BENCHMARKS.md (the fit dominates).
set -euo pipefail
cd "$(dirname "$0")/.."
run="${1:-runs/procedural}"

if ! ls /usr/share/vulkan/icd.d/*.json >/dev/null 2>&1 && command -v apt-get >/dev/null; then
  echo "no Vulkan driver found: installing mesa-vulkan-drivers (lavapipe)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers >/dev/null
fi
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/grloc-target}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
cargo build -p splat -p synth -p trainer -p refine --locked
bin="$CARGO_TARGET_DIR/debug"

mkdir -p "$run"
[ -f "$run/scene/scene.json" ] || "$bin/synth" make-scene --out "$run/scene"
"$bin/synth" info --scene "$run/scene"
[ -f "$run/init.ply" ] || "$bin/synth" init --scene "$run/scene" --max-points "${FIT_INIT_POINTS:-10000}" --out "$run/init.ply"
"$bin/splat" info "$run/init.ply"
iters="${FIT_ITERS:-300}"
[ -f "$run/fit/scene.ply" ] || "$bin/synth" fit --scene "$run/scene" --init "$run/init.ply" --iters "$iters" \
  --cap-max "${FIT_CAP_MAX:-20000}" --out "$run/fit"
"$bin/splat" info "$run/fit/scene.ply"
"$bin/synth" render --scene "$run/scene" --splat "$run/fit/scene.ply" \
  --out "$run/shards" --width 128 --height 96 --views "${RENDER_VIEWS:-400}"
epochs="${TRAIN_EPOCHS:-8}"
"$bin/trainer" fit --shards "$run/shards" --out "$run/grloc" --epochs "$epochs" --batch-size 4 \
  --max-synthetic "${TRAIN_MAX_SYNTHETIC:-200}" --val-scene "$run/scene"
"$bin/trainer" eval --checkpoint "$run/grloc" --scene "$run/scene" --split test --out "$run/grloc/poses.json"
"$bin/refine" --init "$run/grloc/poses.json" --splat "$run/fit/scene.ply" --scene "$run/scene" \
  --out "$run/grloc/refined.json"
echo "done: $run (model $run/fit/scene.ply, shards $run/shards, network $run/grloc, poses $run/grloc/poses.json, refined $run/grloc/refined.json)"
