#!/usr/bin/env bash
# GRLoc / APR seed pairs on a pipeline run's shards, each network scored three ways: the test
# photos (`trainer eval --split test`), the renders at the test poses (`<run>/gap/at-test`,
# `trainer eval-shards`) and the test photos with their median colour cast undone (cast.py's
# gains applied by uncast.py, `eval-shards --domain real`). Rerunning skips every finished job.
#
#   scripts/analysis/seed-pairs.sh                                   # defaults below
#   SEEDS="1 0" SETTINGS="default wbreal" scripts/analysis/seed-pairs.sh
#
# A setting is a name from the table in `flags` below; each job trains to
# `$OUT/<variant>-s<seed>[-<setting>]` and the table of medians is written to `$OUT/pairs.md`
# (rows to append to scripts/analysis/pairs.csv by hand, with their source).
# Needs: scripts/pipeline.sh run on RUN with GAP=1 (the default), python3 with numpy + pillow.
set -euo pipefail
cd "$(dirname "$0")/../.."

: "${RUN:=runs/procedural}" "${OUT:=runs/pairs}" "${SEEDS:=1}" "${SETTINGS:=default}"
# Session 28's schedule: 10 epochs of batch 8 (2000 steps on the pipeline's 1600 views).
: "${EPOCHS:=10}" "${BATCH:=8}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/grloc-target}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
bin="${GRLOC_BIN:-$CARGO_TARGET_DIR/debug}"

flags() {
  case "$1" in
    default) echo "" ;;
    wb04) echo "--wb-jitter 0.04" ;;          # session 28: the sensor's own spread
    wbreal) echo "--wb-jitter 0.04 --wb-jitter-real-only" ;;
    noda) echo "--no-da" ;;
    *) echo "seed-pairs: unknown setting $1 (default, wb04, wbreal, noda)" >&2; exit 2 ;;
  esac
}

# flags runs in a subshell below, where its exit would not stop the script: check names first.
for setting in $SETTINGS; do flags "$setting" >/dev/null; done

at_test="$RUN/gap/at-test"
[ -f "$at_test/manifest.json" ] || { echo "seed-pairs: $at_test/manifest.json missing: run scripts/pipeline.sh (GAP=1) first" >&2; exit 1; }
mkdir -p "$OUT"
uncast="$OUT/at-test-uncast"
if [ ! -f "$uncast/manifest.json" ]; then
  python3 scripts/analysis/cast.py "$at_test" | tee "$OUT/cast.txt"
  read -r r g b < <(sed -n 's/^undo gains: //p' "$OUT/cast.txt")
  python3 scripts/analysis/uncast.py "$at_test" "$uncast" "$r" "$g" "$b"
fi

job_dir() {  # variant seed setting -> the job's folder
  if [ "$3" = default ]; then echo "$OUT/$1-s$2"; else echo "$OUT/$1-s$2-$3"; fi
}

median() {  # poses.json -> "t_cm / r_deg"
  python3 - "$1" <<'PY'
import json, statistics as s, sys
p = json.load(open(sys.argv[1]))["poses"]
print("%.2f / %.2f" % (s.median(e["t_err_cm"] for e in p), s.median(e["r_err_deg"] for e in p)))
PY
}

for seed in $SEEDS; do
  for setting in $SETTINGS; do
    for variant in grloc apr; do
      job=$(job_dir "$variant" "$seed" "$setting")
      # test.json is written only after the fit has finished; a fit rerun resumes after its
      # last finished epoch.
      if [ ! -f "$job/test.json" ]; then
        # shellcheck disable=SC2046
        "$bin/trainer" fit --shards "$RUN/shards" --out "$job" --variant "$variant" \
          --epochs "$EPOCHS" --batch-size "$BATCH" --seed "$seed" $(flags "$setting")
        "$bin/trainer" eval --checkpoint "$job" --scene "$RUN/scene" \
          --split test --test-stride 1 --out "$job/test.json"
      fi
      [ -f "$job/at-test.json" ] || "$bin/trainer" eval-shards --checkpoint "$job" \
        --shards "$at_test" --domain synthetic --out "$job/at-test.json"
      [ -f "$job/uncast.json" ] || "$bin/trainer" eval-shards --checkpoint "$job" \
        --shards "$uncast" --domain real --out "$job/uncast.json"
    done
  done
done

{
  echo "| setting | seed | network | test photos | renders at the test poses | photos, cast undone |"
  echo "|---|---|---|---|---|---|"
  for seed in $SEEDS; do for setting in $SETTINGS; do for variant in grloc apr; do
    job=$(job_dir "$variant" "$seed" "$setting")
    echo "| $setting | $seed | $variant | $(median "$job/test.json") | $(median "$job/at-test.json") | $(median "$job/uncast.json") |"
  done; done; done
} > "$OUT/pairs.md.tmp"
mv "$OUT/pairs.md.tmp" "$OUT/pairs.md"
cat "$OUT/pairs.md"
