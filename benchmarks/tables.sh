#!/bin/bash
# Issue 17: the final tables (docs/results/tables/), every cell from one commit, the tag $TAG.
#
#   benchmarks/tables.sh start      two lanes in the background (logs/tables_lane1.log, logs/tables_lane2.log)
#   benchmarks/tables.sh lane       one lane in the foreground (start it in as many shells as there are cores / 1)
#   benchmarks/tables.sh commands   print the queue
#   python benchmarks/tables.py     the tables, from whatever cells are done (docs/results/tables/)
#   python benchmarks/tables.py status   cells finished per plan, and those training (step, steps/min)
#
# The code comes from a git worktree of the tag at $CODE (made here when missing), put first on PYTHONPATH,
# so that commits to main while the tables fill do not change the code that trains and evaluates them;
# every cell records its commit, and tables.py refuses to mix commits. Each lane works through the queue
# below; `kstar benchmark` skips the cells another lane holds (kstar.locks) and those already done, so
# rerunning this script after an interruption resumes every cell from its last checkpoint.
#
# The queue fills the tables seed by seed (a partial table holds whole seeds), one command per task so that a
# lane trains as soon as its task's store is there, the lanes starting on different tasks: the five Panda
# tasks at 100 demos for KStar, DP-EE and the ST-only ablation (KStar also evaluated with the IK seeded by
# its predicted joints), then ALOHA, then seeds 1 and 2 of both, then the 20-demo column, then DP-J. All
# cells: the cpu config (images), 100 evaluation episodes from seed 100000, IK seeded by the current joints,
# checkpoints chosen by 10 validation episodes from seed 50000. The demonstration stores are collected
# where missing (the experts are deterministic: the same stores as docs/results/benchmark_rgbd, which
# link_stores hard-links when they are on this machine). After each command the lane archives the finished
# cells' small files to docs/results/tables/cells/*.tar.xz (commit them), and a lane starting on a machine without
# outputs/ restores them first (benchmarks/tables.py), so no finished cell is trained twice. A lane skips a
# command whose cells are all finished (it would only collect their store; the queue is filtered once, in one
# process, and each command checked again before it runs), and before the queue each lane
# collects one of the two stores the queue needs first, so that neither waits for the other's collection.
set -e
cd "$(dirname "$0")/.."
REPO=$PWD
TAG=${KSTAR_TABLES_TAG:-tables-v1}
TAG_COMMIT=45b4385cceca2b46cbf9f795ecc654bd4db06570  # tables-v1, made here when a clone lacks the tag
CODE=${KSTAR_TABLES_CODE:-$REPO/../kstar-tables}
OUT=${KSTAR_TABLES_OUT:-$REPO/outputs/tables}
PANDA=sweep_dustpan,pick_laptop,handover_item_easy,push_box,lift_ball  # tables_cells.QUEUE_ORDER: the undecided first
ALOHA=aloha_transfer_cube,aloha_insertion
COMMON="--config cpu --ik-seed current --workers 1 --validate 10 --episodes 100"

tasks() {  # $1 comma-separated tasks, printed one per line, rotated by $LANE - 1 (lanes start on different tasks)
  local list=(${1//,/ }) n i
  n=${#list[@]}
  for ((i = 0; i < n; i++)); do echo "${list[$(((i + ${LANE:-1} - 1) % n))]}"; done
}

panda100() {  # $1 task, $2 seeds: KStar, KStar with the predicted-joint IK seed, then DP-EE and ST-only
  echo "--tasks $1 --demos 100 --policies kstar --seeds $2 --out $OUT/panda100"
  echo "--tasks $1 --demos 100 --policies kstar --seeds $2 --ik-seed predicted --out $OUT/panda100"
  echo "--tasks $1 --demos 100 --policies kstar,dp-ee,st-only --seeds $2 --out $OUT/panda100"
}

queue() {  # one command per task, so that a lane trains as soon as its task's store is collected
  local t
  # 1. seed 0 of the five Panda tasks at 100 demos: KStar, its extra row (the same checkpoint, the IK seeded
  #    by the predicted joints: evaluated at once, while the weights are on this machine), DP-EE, ST-only
  for t in $(tasks $PANDA); do panda100 "$t" 1; done
  for t in $(tasks $ALOHA); do echo "--tasks $t --demos 50 --policies kstar,dp-ee --seeds 1 --out $OUT/aloha"; done
  # 2. seeds 1 and 2 of the same, one seed at a time
  for n in 2 3; do
    for t in $(tasks $PANDA); do panda100 "$t" $n; done
    for t in $(tasks $ALOHA); do echo "--tasks $t --demos 50 --policies kstar,dp-ee --seeds $n --out $OUT/aloha"; done
  done
  # 3. the 20-demo column (the first 20 demos of each store), then DP-J in both columns
  for t in $(tasks $PANDA); do echo "--tasks $t --demos 20 --policies kstar,dp-ee --seeds 3 --out $OUT/panda20"; done
  for t in $(tasks $PANDA); do echo "--tasks $t --demos 100 --policies dp-j --seeds 3 --out $OUT/panda100"; done
  for t in $(tasks $PANDA); do echo "--tasks $t --demos 20 --policies dp-j --seeds 3 --out $OUT/panda20"; done
}

code() {  # the worktree of $TAG
  if [ "$TAG" = tables-v1 ] && ! git rev-parse -q --verify "refs/tags/$TAG" >/dev/null; then
    git tag "$TAG" "$TAG_COMMIT"
  fi
  if [ ! -d "$CODE/src/kstar" ]; then
    git worktree prune  # a worktree registered here whose folder is gone
    git worktree add --detach "$CODE" "$TAG" >&2
  fi
  test "$(git -C "$CODE" rev-parse HEAD)" = "$(git rev-parse "$TAG^{commit}")" || {
    echo "error: $CODE is not at $TAG; remove it (git worktree remove $CODE) and rerun" >&2; exit 2; }
}

link_stores() {  # the 100-demo Panda stores and the 50-demo ALOHA stores already collected, hard-linked
  mkdir -p "$OUT/panda100/data" "$OUT/aloha/data" "$OUT/panda20"
  for t in ${PANDA//,/ }; do
    src=outputs/rgbd9/data/${t}_rgbd96
    [ -d "$src" ] && [ ! -e "$OUT/panda100/data/${t}_rgbd96" ] && cp -al "$src" "$OUT/panda100/data/"
  done
  for t in ${ALOHA//,/ }; do
    src=outputs/rgbd10_aloha/data/${t}_rgbd96
    [ -d "$src" ] && [ ! -e "$OUT/aloha/data/${t}_rgbd96" ] && cp -al "$src" "$OUT/aloha/data/"
  done
  [ -e "$OUT/panda20/data" ] || ln -s ../panda100/data "$OUT/panda20/data"  # the first 20 of each store
}

lane() {
  code
  link_stores
  export OMP_NUM_THREADS=1 MUJOCO_GL=egl PYTHONUNBUFFERED=1 PYTHONPATH=$CODE/src
  .venv/bin/python benchmarks/tables.py restore  # the cells finished in earlier sessions (docs/results/tables/cells)
  .venv/bin/python benchmarks/tables.py collect || echo "$(date +%T) collect failed (exit $?): the queue collects"
  # the commands with a cell left, found in one process (a finished cell stays finished); each is checked again
  # before it runs, since the other lane may have finished it meanwhile; should the filter fail, the whole queue
  queue | { .venv/bin/python benchmarks/tables.py pending - ||
    { echo "$(date +%T) the queue's filter failed (exit $?): every command is checked" >&2; queue; }; } |
  while read -r args; do
    # shellcheck disable=SC2086
    .venv/bin/python benchmarks/tables.py pending $COMMON $args >/dev/null || continue  # all its cells done
    echo "$(date +%T) kstar benchmark $COMMON $args"
    # shellcheck disable=SC2086
    .venv/bin/kstar benchmark $COMMON $args --quiet </dev/null || echo "$(date +%T) failed (exit $?)"
    .venv/bin/python benchmarks/tables.py archive
  done
  echo "$(date +%T) queue done"
}

case "${1:-}" in
  commands) queue | sed "s|^|kstar benchmark $COMMON |" ;;
  lane) lane ;;
  start)
    mkdir -p logs
    code
    link_stores
    LANE=1 nohup nice -n 5 "$0" lane >logs/tables_lane1.log 2>&1 &
    sleep 60  # the second lane starts after the first has claimed its store
    LANE=2 nohup nice -n 5 "$0" lane >logs/tables_lane2.log 2>&1 &
    echo "two lanes started: logs/tables_lane1.log, logs/tables_lane2.log" ;;
  *) sed -n '2,8p' "$0"; exit 2 ;;
esac
