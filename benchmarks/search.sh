#!/usr/bin/env bash
# The label-free recipe search (issue 57) on the development band: one `kstar benchmark` cell per recipe.
#   benchmarks/search.sh lane NAME [--set FIELD=VALUE ...]   run (or resume) recipe NAME, then archive it
#   benchmarks/search.sh refit SRC NAME STEPS [AUG]          recipe SRC + a head refit (reuses SRC's training),
#                                                            AUG augmented copies per sample (head_refit_augment)
#   benchmarks/search.sh archive NAME                        pack NAME's reports into docs/results/search/NAME.json
# Every cell: KSTAR_SEARCH_TASK (default push_box), KSTAR_SEARCH_DEMOS (100) robot-only demonstrations (seed 0
# up), KSTAR_SEARCH_POLICY (kstar), the `cpu` preset (which reads no object state) with the recipe's --set
# fields, training seeds 0 .. KSTAR_SEARCH_SEEDS-1 (1), checkpoints chosen on 10 validation episodes (50000
# up), 100 evaluation episodes on the development band (150000 up), IK seeded by the current joints. One lane
# per core (OMP_NUM_THREADS=1). The test band is never touched here. command.txt records the variables.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${KSTAR_SEARCH_OUT:-outputs/search}
TASK=${KSTAR_SEARCH_TASK:-push_box}
DEMOS=${KSTAR_SEARCH_DEMOS:-100}
POLICY=${KSTAR_SEARCH_POLICY:-kstar}
SEEDS=${KSTAR_SEARCH_SEEDS:-1}  # training seeds 0 .. SEEDS-1; a rerun with more seeds trains only the new ones
DATA=$OUT/data_t2  # task version 2 (the RLBench2-faithful scenes); tables v1's stores stay in $OUT/data
STORE=$DATA/${TASK}_rgbd96

store() {  # the shared robot-only store (collected once; lanes started together take turns by flock)
  mkdir -p "$DATA"
  exec 9>"$DATA/.${TASK}_rgbd96.collect"
  flock 9
  .venv/bin/kstar collect --task "$TASK" --demos "$DEMOS" --out "$STORE" --cameras front,wrist_left,wrist_right \
    --image-size 96 --robot-only --workers 1 --quiet $([ -e "$STORE/zarr.json" ] && echo --resume)
  flock -u 9
}

archive() {  # $1 recipe: its report, per-episode evaluation, validation record, config and run record
  local name=$1 run dest s
  mkdir -p "docs/results/search/$name"
  for f in report.md summary.json command.txt; do
    [ -f "$OUT/$name/$f" ] && cp "$OUT/$name/$f" "docs/results/search/$name/"
  done
  for run in "$OUT/$name/runs/$TASK/$POLICY"/d${DEMOS}_s*; do
    s=${run##*_s}
    dest=docs/results/search/$name
    [ "$s" = 0 ] || dest=$dest/seed$s  # seed 0 in the recipe's folder, each further seed in seedN/
    mkdir -p "$dest"
    for f in config.json run.json validation.jsonl eval_*.json; do
      for g in "$run"/$f; do [ -f "$g" ] && cp "$g" "$dest/"; done
    done
  done
  .venv/bin/python benchmarks/search_report.py --pack "$name" >/dev/null  # one file per cell, the index rewritten
  echo "$(date +%T) archived $name in docs/results/search/$name.json"
}

case "${1:-}" in
  lane)
    name=$2; shift 2
    if [ -f "$OUT/$name/command.txt" ] && ! grep -q KSTAR_TASK_VERSION=2 "$OUT/$name/command.txt"; then
      echo "error: cell $name ran on the v1 tasks; give the v2 cell a new name" >&2; exit 2
    fi
    export OMP_NUM_THREADS=1 MUJOCO_GL=egl PYTHONUNBUFFERED=1
    store
    mkdir -p "$OUT/$name"
    [ -e "$OUT/$name/data" ] || ln -s ../data_t2 "$OUT/$name/data"
    sets=()
    for s in "$@"; do sets+=("$s"); done
    printf '%s\n' "KSTAR_TASK_VERSION=2 KSTAR_SEARCH_TASK=$TASK KSTAR_SEARCH_POLICY=$POLICY KSTAR_SEARCH_DEMOS=$DEMOS KSTAR_SEARCH_SEEDS=$SEEDS \
benchmarks/search.sh lane $name ${sets[*]:-}" \
      >"$OUT/$name/command.txt"
    .venv/bin/kstar benchmark --tasks "$TASK" --demos "$DEMOS" --policies "$POLICY" --seeds "$SEEDS" --config cpu \
      --ik-seed current --workers 1 --validate 10 --episodes 100 --seed 150000 --out "$OUT/$name" --quiet "${sets[@]}"
    archive "$name" ;;
  refit)  # refit SRC NAME STEPS [AUG]: recipe SRC + a head refit of STEPS (kstar.policy.refit), reusing SRC's training
    src=$2 name=$3 rsteps=$4 raug=${5:-0}
    [ -d "$OUT/$src/runs/$TASK/$POLICY" ] || { echo "error: no trained $POLICY runs of $TASK in $OUT/$src" >&2; exit 2; }
    export OMP_NUM_THREADS=1 MUJOCO_GL=egl PYTHONUNBUFFERED=1
    mkdir -p "$OUT/$name/runs/$TASK/$POLICY"
    [ -e "$OUT/$name/data" ] || ln -s ../data_t2 "$OUT/$name/data"
    sets=$(sed -n 's/.*benchmarks\/search.sh lane [^ ]* *//p' "$OUT/$src/command.txt")
    printf '%s\n' "KSTAR_TASK_VERSION=2 KSTAR_SEARCH_TASK=$TASK KSTAR_SEARCH_POLICY=$POLICY KSTAR_SEARCH_DEMOS=$DEMOS KSTAR_SEARCH_SEEDS=$SEEDS \
benchmarks/search.sh refit $src $name $rsteps${5:+ $raug}" >"$OUT/$name/command.txt"
    for s in $(seq 0 $((SEEDS - 1))); do
      dst=$OUT/$name/runs/$TASK/$POLICY/d${DEMOS}_s$s
      if [ ! -f "$dst/.refit_done" ]; then
        rm -rf "$dst"
        cp -r "$OUT/$src/runs/$TASK/$POLICY/d${DEMOS}_s$s" "$dst"
        rm -f "$dst"/eval_*.json
        .venv/bin/python benchmarks/refit_cell.py "$dst" --steps "$rsteps" --augment "$raug" --data "$STORE" \
          --validate 10 --ik-seed current
        touch "$dst/.refit_done"
      fi
    done
    # shellcheck disable=SC2086
    .venv/bin/kstar benchmark --tasks "$TASK" --demos "$DEMOS" --policies "$POLICY" --seeds "$SEEDS" --config cpu \
      --ik-seed current --workers 1 --validate 10 --episodes 100 --seed 150000 --out "$OUT/$name" --quiet $sets \
      --set head_refit_steps="$rsteps" --set head_refit_augment="$raug"
    archive "$name" ;;
  archive) archive "$2" ;;
  *) sed -n '2,8p' "$0"; exit 2 ;;
esac
