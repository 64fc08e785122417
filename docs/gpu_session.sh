#!/usr/bin/env bash
# The GPU session that produced the numbers in docs/benchmarks.md and results/: every stage, in order, with
# its time cap. Run from the repository root on a GPU machine with the requirements installed:
#     bash docs/gpu_session.sh            # ~24 min on one H100/H200
# Everything lands in $JOB (default /tmp/job): log.txt, env_bench.jsonl, depth_bench.jsonl, the teacher and
# student run folders, evaluation results, and results.tar.gz holding all the small files.
# The sizes are variables so the same script can be dry-run on a CPU with a few worlds:
#     WORLDS=16 BENCH_WORLDS="8" TEACHER_MIN=1 STUDENT_MIN=0.5 EVAL_ENVS=16 EVAL_EPISODES=2 \
#         STUDENT_WORLDS=4 DEPTH_PX="32" bash docs/gpu_session.sh
set -u
JOB=${JOB:-/tmp/job}
WORLDS=${WORLDS:-8192}
BENCH_WORLDS=${BENCH_WORLDS:-"8192 4096"}  # last: learning results come first when device time is short
BENCH_STEPS=${BENCH_STEPS:-100}
DEPTH_PX=${DEPTH_PX:-"64 128"}
DEPTH_WORLDS=${DEPTH_WORLDS:-"1024 4096 8192"}
TEACHER_MIN=${TEACHER_MIN:-10}
STUDENT_MIN=${STUDENT_MIN:-4}
STUDENT_WORLDS=${STUDENT_WORLDS:-2048}
EVAL_ENVS=${EVAL_ENVS:-512}
EVAL_EPISODES=${EVAL_EPISODES:-100}
mkdir -p "$JOB"
export PYTHONUNBUFFERED=1
if [ -n "${COPY_TO:-}" ]; then  # run from a private copy, so that a re-synced working tree cannot change later stages
    rm -rf "$COPY_TO" && mkdir -p "$COPY_TO" && tar c --exclude=./.gpu --exclude=./runs . | tar x -C "$COPY_TO" && cd "$COPY_TO"
fi
REPO=$PWD
log() { pack; echo "=== $(date +%T) $*" | tee -a "$JOB/log.txt"; echo "$*" > "$JOB/STAGE"; }
pack() {  # every small result so far in one file, refreshed at each stage
    cp runs/teacher/progress.csv runs/teacher/learning_curve.png runs/teacher/config.json "$JOB/" 2>/dev/null
    cp runs/student/progress.csv "$JOB/student_progress.csv" 2>/dev/null
    (cd "$JOB" && tar czf results.tar.gz --ignore-failed-read log.txt env_bench.jsonl depth_bench.jsonl progress.csv \
        learning_curve.png config.json student_progress.csv -C "$REPO" results 2>/dev/null)
}
run() { "$@" 2>&1 | grep -v --line-buffered '^To disable the print warning' >> "$JOB/log.txt"; }

log "start"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv >> "$JOB/log.txt" 2>&1
python3 -c 'import warp, newton, torch; print("warp", warp.__version__, "newton", newton.__version__, "torch", torch.__version__)' >> "$JOB/log.txt" 2>&1

log "teacher training: $WORLDS worlds, $TEACHER_MIN min"
run timeout $(python3 -c "print(int($TEACHER_MIN*60+240))") python3 train_teacher.py --name teacher --num-envs "$WORLDS" \
    --max-minutes "$TEACHER_MIN" --checkpoint-every 20 --bench-every 20
# the committed teacher: the latest checkpoint without optimiser and RNG state (what evaluation and the student need)
python3 - <<'EOF' >> "$JOB/log.txt" 2>&1
from models import load_checkpoint, save_checkpoint
import os
payload = load_checkpoint("runs/teacher/checkpoint.pt", "cpu", ("format", "agent", "model", "env"))
os.makedirs("checkpoints", exist_ok=True)
save_checkpoint("checkpoints/teacher.pt", {k: v for k, v in payload.items() if k not in ("optimizer", "rng")})
print("checkpoints/teacher.pt", os.path.getsize("checkpoints/teacher.pt"), "bytes")
EOF
cp checkpoints/teacher.pt runs/teacher/checkpoint.pt "$JOB/" 2>/dev/null && mv "$JOB/checkpoint.pt" "$JOB/teacher_full.pt"

log "teacher evaluation: training objects"
run timeout 300 python3 evaluate.py --checkpoint checkpoints/teacher.pt --out results/teacher_train \
    --num-envs "$EVAL_ENVS" --episodes-per-object "$EVAL_EPISODES" --video results/teacher_train/catches.gif
log "depth benchmark: $DEPTH_PX px, worlds $DEPTH_WORLDS"
run timeout 200 python3 env.py --bench --worlds $DEPTH_WORLDS --steps 12 --depth $DEPTH_PX --skip-plain
grep '^{' "$JOB/log.txt" | grep depth_px > "$JOB/depth_bench.jsonl"

log "student distillation: $STUDENT_WORLDS worlds, $STUDENT_MIN min"
run timeout $(python3 -c "print(int($STUDENT_MIN*60+180))") python3 train_student.py --name student \
    --teacher checkpoints/teacher.pt --num-envs "$STUDENT_WORLDS" --max-minutes "$STUDENT_MIN"
cp runs/student/checkpoint.pt "$JOB/student.pt" 2>/dev/null
log "student evaluation: training objects"
run timeout 300 python3 evaluate.py --policy student --checkpoint runs/student/checkpoint.pt \
    --out results/student_train --num-envs "$EVAL_ENVS" --episodes-per-object "$EVAL_EPISODES"

log "teacher evaluation: novel objects"
run timeout 300 python3 evaluate.py --checkpoint checkpoints/teacher.pt --novel --out results/teacher_novel \
    --num-envs "$EVAL_ENVS" --episodes-per-object "$EVAL_EPISODES"

log "env benchmark (random actions): worlds $BENCH_WORLDS"
run timeout 420 python3 env.py --bench --worlds $BENCH_WORLDS --steps "$BENCH_STEPS"
run timeout 200 python3 env.py --bench --worlds "${BENCH_WORLDS%% *}" --steps "$BENCH_STEPS" --capture-refresh  # the largest size again
grep '^{' "$JOB/log.txt" | grep -v depth_px > "$JOB/env_bench.jsonl"

log "done"
