#!/usr/bin/env bash
# The whole GRLoc pipeline into one run folder; rerunning reuses every stage that finished.
#
#   scripts/pipeline.sh                          # built-in procedural scene, CPU-sized (15-22 min on 2 cores)
#   SCENE_SEED=1 scripts/pipeline.sh --run runs/room1     # another procedural room
#   SCENE_TRAIN_SEQUENCES=2 scripts/pipeline.sh --run runs/sparse # half the training paths
#   SCENE_WB_SPREAD=0 scripts/pipeline.sh --run runs/nowb   # no white-balance cast between paths
#   scripts/pipeline.sh --scene chess --data-root data      # a 7-Scenes scene on disk
#   scripts/pipeline.sh --scene KingsCollege --data-root data   # a Cambridge scene on disk
#
# Stages: [make the procedural scene] -> synth init -> synth fit -> synth render (real frames +
# perturbed views into shards) -> trainer fit (GRLoc) -> trainer eval (test split) -> refine
# (GRLoc_ref) -> result table (`<run>/results.md`, per-stage seconds in `<run>/timings.tsv`) ->
# where the error comes from (`<run>/gap.md`: the network scored on sets from its own training
# data out to the test photos; GAP=0 skips it).
#
# Every size and budget below is an environment variable with its default written once here.
# The procedural defaults are sized for a 2-core CPU machine with lavapipe; a dataset scene
# gets the larger defaults of the second block (raise them further on a GPU: the paper trains
# Swin-V2-L at 256x192 for far longer than a CPU allows).
set -euo pipefail
cd "$(dirname "$0")/.."

scene=procedural
data_root=""
run=""
while [ $# -gt 0 ]; do
  case "$1" in
    --scene) scene="$2"; shift 2 ;;
    --data-root) data_root="$2"; shift 2 ;;
    --run) run="$2"; shift 2 ;;
    -h|--help) sed -n '2,20p' "$0"; exit 0 ;;
    *) echo "pipeline: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
run="${run:-runs/$scene}"

if [ "$scene" = procedural ]; then
  : "${SCENE_WIDTH:=160}" "${SCENE_HEIGHT:=120}" "${SCENE_FRAMES:=100}" "${SCENE_SEED:=0}"
  # SCENE_TRAIN_SEQUENCES (unset: synth make-scene's default, 4) training sequences of
  # SCENE_FRAMES each; the test sequence is the one after them, so another count is another
  # test path too. SCENE_WB_SPREAD (unset: make-scene's default) is each sequence's
  # white-balance spread; 0 is the control scene without the casts between paths.
  # Fit: 1500 steps, 40k Gaussians (27.6-28.0 dB colour-corrected, 1.35 cm median depth error on
  # the held-out sequence; 20k reached 27.17 dB / 1.82 cm: BENCHMARKS.md, "synth fit"). The
  # larger model is what lets refine correct the network's poses (BENCHMARKS.md, "refine",
  # session 9: 20k gave 1.3x, 40k 11x from the same poses). Init points as synth fit's own
  # (half the budget).
  : "${FIT_ITERS:=1500}" "${FIT_CAP_MAX:=40000}"
  : "${FIT_INIT_POINTS:=$((FIT_CAP_MAX / 2))}"
  : "${RENDER_VIEWS:=1600}" "${RENDER_WIDTH:=128}" "${RENDER_HEIGHT:=96}"
  : "${TRAIN_EPOCHS:=2}" "${TRAIN_BATCH:=4}" "${TRAIN_MAX_SYNTHETIC:=0}" "${TRAIN_BACKBONE:=nano}"
else
  : "${FIT_INIT_POINTS:=50000}" "${FIT_ITERS:=3000}" "${FIT_CAP_MAX:=200000}"
  : "${RENDER_VIEWS:=800}" "${RENDER_WIDTH:=256}" "${RENDER_HEIGHT:=192}"
  : "${TRAIN_EPOCHS:=30}" "${TRAIN_BATCH:=4}" "${TRAIN_MAX_SYNTHETIC:=0}" "${TRAIN_BACKBONE:=nano}"
fi
# TRAIN_LR (unset: trainer fit's own default, see `trainer fit --help`; sessions 1-12 trained at 1e-3).
# TRAIN_INIT_FROM (unset: a backbone trained from scratch): another run's network folder
# (`<run>/grloc` of a pipeline run on another scene, same TRAIN_BACKBONE), whose backbones and
# fusion necks this run's network starts from (`trainer fit --init-from`; BENCHMARKS.md, trainer,
# "Session 21" and "Session 22"). The stage reruns when the path changes; the trainer's own run
# key holds the network's content, so a retrained source restarts that stage's checkpoint.
# The gap table's held-out views: GAP_VIEWS drawn as the training views but with another
# perturbation seed (BENCHMARKS.md, trainer, "Session 24").
: "${GAP:=1}" "${GAP_VIEWS:=$((RENDER_VIEWS / 4))}" "${GAP_SEED:=7}"
# Evaluate and refine on the whole test set (RAP, DSAC*, ACE do): medians of 25 frames moved
# by tens of centimetres between runs.
: "${EVAL_STRIDE:=1}"

if ! ls /usr/share/vulkan/icd.d/*.json >/dev/null 2>&1 && command -v apt-get >/dev/null; then
  echo "no Vulkan driver found: installing mesa-vulkan-drivers (lavapipe)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers >/dev/null
fi
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/grloc-target}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
# GRLOC_BIN names a folder with built binaries (the workspace test uses it); otherwise build the
# workspace set, as `cargo test --workspace` builds it: one build of each heavy crate.
if [ -n "${GRLOC_BIN:-}" ]; then
  bin="$GRLOC_BIN"
else
  cargo build --workspace --bins --locked
  bin="$CARGO_TARGET_DIR/debug"
fi

mkdir -p "$run"
timings="$run/timings.tsv"
[ -f "$timings" ] || printf 'stage\tseconds\n' >"$timings"

mkdir -p "$run/.done"
# stage NAME OUTPUT CMD...: runs CMD unless stage NAME finished in an earlier run with the same
# command (binary folder aside), the same binary (its content hash: a rebuilt program, whose
# defaults or fixes may differ, reruns its stage) and every stage before it was reused; records
# its wall time (replacing an earlier run's line). A stage that must run again because its
# command, its binary or an earlier stage changed starts from an empty OUTPUT; one killed
# half-way (no marker) keeps OUTPUT, and the commands resume from it (fit, render, trainer fit;
# refine from its journal beside OUTPUT, which starts afresh by itself when its inputs changed).
changed=0
stage() {
  local name="$1" output="$2"; shift 2
  local marker="$run/.done/$name" want
  want="${1##*/} $(sha256sum "$1" | cut -c1-16) ${*:2}"
  if [ -e "$marker" ] && [ "$changed" = 0 ] && [ "$(cat "$marker")" = "$want" ]; then
    echo "== $name: done in an earlier run"; return
  fi
  # Only an earlier run's output is announced and removed: a first run says nothing of it.
  if [ -e "$output" ] && { [ -e "$marker" ] || [ "$changed" = 1 ]; }; then
    echo "== $name: its settings, its program or an earlier stage changed since the last run: starting afresh"
    rm -rf "$output"
  fi
  changed=1
  rm -f "$marker"
  echo "== $name"
  local t0; t0=$(date +%s.%N)
  "$@"
  local seconds; seconds=$(echo "$(date +%s.%N) - $t0" | bc)
  awk -F'\t' -v s="$name" '$1 != s' "$timings" >"$timings.tmp" && mv "$timings.tmp" "$timings"
  printf '%s\t%.1f\n' "$name" "$seconds" >>"$timings"
  printf '%s\n' "$want" >"$marker"
}

# Where the network's error comes from: scored from the data it trained on outward (its training
# photos, its synthetic views, views drawn the same way but not trained on, renders at the test
# poses, the test photos). A small step from the renders at the test poses to the photos is the
# photos' domain; a large one from the trained-on views to the held-out ones is coverage (more
# views, `RENDER_VIEWS`, help; BENCHMARKS.md, trainer, "Session 24").
gap_stages() {
  local gap="$run/gap" n_test
  n_test=$("$bin/synth" info "${scene_args[@]}" | awk '$1 == "test" && $3 == "frames" {print $2}')
  [ -n "$n_test" ] || { echo "pipeline: synth info printed no test frame count" >&2; exit 1; }
  local render=("$bin/synth" render "${scene_args[@]}" --splat "$run/fit/scene.ply"
    --width "$RENDER_WIDTH" --height "$RENDER_HEIGHT")
  stage gap-render-test "$gap/at-test" "${render[@]}" --out "$gap/at-test" --around test \
    --views "$n_test" --trans 0 --rot 0
  stage gap-render-heldout "$gap/heldout" "${render[@]}" --out "$gap/heldout" \
    --views "$GAP_VIEWS" --seed "$GAP_SEED"
  local rows=() set shards domain
  for set in training-photos:shards:real trained-views:shards:synthetic \
    heldout-views:heldout:synthetic renders-at-test:at-test:synthetic test-photos:at-test:real; do
    IFS=: read -r set shards domain <<<"$set"
    [ "$shards" = shards ] && shards="$run/shards" || shards="$gap/$shards"
    stage "gap-$set" "$gap/$set.json" "$bin/trainer" eval-shards --checkpoint "$run/grloc" \
      --shards "$shards" --domain "$domain" --out "$gap/$set.json"
    rows+=("$set=$gap/$set.json")
  done
  "$bin/synth" compare "${rows[@]}" --axes --out "$run/gap.md"
}

if [ "$scene" = procedural ]; then
  scene_dir="$run/scene"
  stage make-scene "$scene_dir" "$bin/synth" make-scene --out "$scene_dir" \
    --width "$SCENE_WIDTH" --height "$SCENE_HEIGHT" --frames "$SCENE_FRAMES" --seed "$SCENE_SEED" \
    ${SCENE_TRAIN_SEQUENCES:+--train-sequences "$SCENE_TRAIN_SEQUENCES"} \
    ${SCENE_WB_SPREAD:+--white-balance-spread "$SCENE_WB_SPREAD"}
  scene_args=(--scene "$scene_dir")
else
  # Cambridge images are resized to this height (DSAC*/ACE/RAP: 480); 7-Scenes ignores it.
  scene_args=(--scene "$scene" --data-root "${data_root:-data}" --cambridge-height "${CAMBRIDGE_HEIGHT:-480}")
fi
"$bin/synth" info "${scene_args[@]}"

stage init "$run/init.ply" "$bin/synth" init "${scene_args[@]}" --max-points "$FIT_INIT_POINTS" --out "$run/init.ply"
stage fit "$run/fit" "$bin/synth" fit "${scene_args[@]}" --init "$run/init.ply" \
  --iters "$FIT_ITERS" --cap-max "$FIT_CAP_MAX" --checkpoint-every 100 --out "$run/fit"
stage render "$run/shards" "$bin/synth" render "${scene_args[@]}" --splat "$run/fit/scene.ply" \
  --out "$run/shards" --width "$RENDER_WIDTH" --height "$RENDER_HEIGHT" --views "$RENDER_VIEWS"
val_args=(--val-scene "${scene_args[1]}")
[ -n "$data_root" ] && val_args+=(--val-data-root "$data_root")
stage trainer-fit "$run/grloc" "$bin/trainer" fit --shards "$run/shards" \
  --out "$run/grloc" --backbone "$TRAIN_BACKBONE" --epochs "$TRAIN_EPOCHS" --batch-size "$TRAIN_BATCH" \
  --max-synthetic "$TRAIN_MAX_SYNTHETIC" ${TRAIN_LR:+--lr "$TRAIN_LR"} \
  ${TRAIN_INIT_FROM:+--init-from "$TRAIN_INIT_FROM"} "${val_args[@]}"
stage trainer-eval "$run/grloc/poses.json" "$bin/trainer" eval --checkpoint "$run/grloc" "${scene_args[@]}" \
  --split test --test-stride "$EVAL_STRIDE" --out "$run/grloc/poses.json"
stage refine "$run/grloc/refined.json" "$bin/refine" --init "$run/grloc/poses.json" --splat "$run/fit/scene.ply" \
  "${scene_args[@]}" --test-stride "$EVAL_STRIDE" --out "$run/grloc/refined.json"

"$bin/synth" compare "GRLoc=$run/grloc/poses.json" "GRLoc_ref=$run/grloc/refined.json" --out "$run/results.md"
if [ "$GAP" = 1 ]; then gap_stages; fi
echo "stage seconds ($timings):"
column -t "$timings" 2>/dev/null || cat "$timings"
echo "done: $run (model $run/fit/scene.ply, shards $run/shards, network $run/grloc, results $run/results.md)"
