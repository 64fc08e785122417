#!/usr/bin/env bash
# Several evaluate.py toss sets of several policies at once on one lent card, brought back as ONE file of $OUT.
#
# Why one file: a call brings back at most 8 files of $OUT (16 MiB each, 64 MiB together), and $OUT is emptied for
# the next call. The fifty-fifth session wrote 16 novel-object reports and their logs straight into $OUT: 8 of 56
# files came back (the logs of one policy), the reports were gone by the next call, and the 16 evaluations (180 s of
# device time) ran again. This script writes under WORK, then packs every report and log into $OUT/eval_sets.tgz.
#
#     SETS="0 1 2 3 4 5 6 7" EVAL_EXTRA="--novel --paired-tosses" \
#         bash docs/gpu_eval_sets.sh ctrl=/tmp/repoA/runs/teacher/checkpoint.pt ent=/tmp/repoB/runs/teacher/checkpoint.pt
#
# Each NAME=CHECKPOINT gets one evaluate.py per set, all running at once (16 of 512 worlds fit an H100: 180 s for 18
# novel objects x 50 episodes each). In the tarball: NAME_seedS/results.{json,md} (no PNGs: a multi-set folder's
# numbers are in its results.json) and NAME_seedS.log. Printed: each set's success line, then each policy's sets pooled
# (docs/pool_seeds.py). Exits 1, naming them, when any evaluation failed; the others are packed all the same.
# On the CPU (the test): EVAL_ENVS=12 EVAL_EPISODES=1 EVAL_EXTRA="--bench-tosses none" OUT=/tmp/o bash docs/gpu_eval_sets.sh ...
# Run from the repository root (evaluate.py is run from here; PYTHONPATH as the lent machine needs it).
# Two groups with different SETS or EVAL_EXTRA in one call (the fifty-ninth session: a baseline's training sets beside
# the arms' novel sets): give each its own OUT=$OUT/name and WORK, start the first with `&`, keep its pid ($!) and
# `wait` on it; a `pgrep -f` on a word of the command line matches the call's own shell and never returns.
set -u
: "${OUT:?OUT: the folder whose files the call brings back}"
[ $# -ge 1 ] || { echo "usage: bash docs/gpu_eval_sets.sh NAME=CHECKPOINT [NAME=CHECKPOINT ...]" >&2; exit 2; }
SETS=${SETS:-"0 1 2 3 4 5 6 7"}  # evaluate.py --seed of each toss set
EVAL_ENVS=${EVAL_ENVS:-512}  # worlds per evaluation (the GPU sets' protocol)
EVAL_EPISODES=${EVAL_EPISODES:-50}  # episodes per object per set
EVAL_EXTRA=${EVAL_EXTRA:-}  # more evaluate.py flags, e.g. "--novel --paired-tosses"
WORK=${WORK:-/tmp/eval_sets}  # where the reports are written before packing
for pair in "$@"; do
    name=${pair%%=*}
    [ "$name" != "$pair" ] && [ -n "$name" ] || { echo "not NAME=CHECKPOINT: $pair" >&2; exit 2; }
    case $name in *[!A-Za-z0-9._-]*) echo "NAME may hold letters, digits, '.', '_' and '-' only: $name" >&2; exit 2;; esac
done
rm -rf "$WORK" && mkdir -p "$WORK" "$OUT"
t0=$(date +%s)
pids=() labels=()
for pair in "$@"; do
    name=${pair%%=*} ckpt=${pair#*=}
    for s in $SETS; do
        # shellcheck disable=SC2086  # EVAL_EXTRA: several flags, split on spaces
        python3 evaluate.py --checkpoint "$ckpt" --num-envs "$EVAL_ENVS" --episodes-per-object "$EVAL_EPISODES" \
            --seed "$s" $EVAL_EXTRA --out "$WORK/${name}_seed$s" > "$WORK/${name}_seed$s.log" 2>&1 &
        pids+=($!) labels+=("${name}_seed$s")
    done
done
failed=()
for i in "${!pids[@]}"; do wait "${pids[$i]}" || failed+=("${labels[$i]}"); done
rm -f "$WORK"/*/*.png
tar czf "$OUT/eval_sets.tgz" -C "$WORK" .
for label in "${labels[@]}"; do
    echo "$label: $(grep -h '^success' "$WORK/$label.log" | tail -1)"
done
pool=()
for pair in "$@"; do
    name=${pair%%=*} reports=()
    for s in $SETS; do [ -e "$WORK/${name}_seed$s/results.json" ] && reports+=("$WORK/${name}_seed$s"); done
    [ ${#reports[@]} -gt 0 ] && pool+=(--policy "$name" "${reports[@]}")
done
[ ${#pool[@]} -gt 0 ] && python3 docs/pool_seeds.py "${pool[@]}" 2>&1 | grep -v '^wrote'
echo "${#labels[@]} evaluations in $(( $(date +%s) - t0 )) s; packed $(du -h "$OUT/eval_sets.tgz" | cut -f1) as $OUT/eval_sets.tgz"
if [ ${#failed[@]} -gt 0 ]; then
    for label in "${failed[@]}"; do echo "FAILED $label: $(tail -1 "$WORK/$label.log")"; done
    exit 1
fi
