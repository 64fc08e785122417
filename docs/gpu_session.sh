#!/usr/bin/env bash
# One GPU session, every stage in order with its time cap: what produced the GPU numbers in docs/benchmarks.md and
# results/. Run from the repository root on a GPU machine with the requirements installed:
#     bash docs/gpu_session.sh            # ~27 min on one H100/H200 (the first stage pays the ~4 min cold compile)
# Everything lands in $JOB (default /tmp/job): log.txt, update_bench.jsonl, env_bench.jsonl, the teacher (and
# student) run folders, evaluation results, and results.tar.gz holding all the small files.
# Stages: (0) optional, the committed teacher on the protocol before anything else (PRE_EVAL=1); (1) the PPO update's RNN pass, step loop vs segments -> pick the faster; (2) the environment under the
# committed teacher (in-hand contact load), eager vs captured refresh -> pick the faster; (2b) optional A/B of two
# fresh teachers, joint-space vs palm-space arm actions (ARM_AB_MIN); (3) teacher training (TEACHER_MIN=0: none);
# (4) evaluations (training objects with a GIF, more toss sets at once with TEACHER_EVAL_SEEDS, novel objects); (5) optional student; (6) the kernel cache packed for
# the next session; (7) physics-setting benchmark under the teacher; (8) random-action benchmark at 1024, 4096 and 8192 worlds, and the
# eager refresh and each PLAIN_SETS line at the largest.
# On a lent machine that can be taken back mid-run (it happened twice in the fifth session, and everything not yet
# fetched was lost): start this in the background (setsid nohup ... &), then poll every ~90 s with a command that
# copies runs/teacher*/checkpoint.pt and progress.csv (checkpoints every 20 updates, ~60 s) and $JOB/log.txt out.
# The thirteenth session lost two machines 2 and 4 minutes into training, with polls 110-150 s apart: the first poll
# soon after the first checkpoint (~60 s past the first update), and none longer than ~90 s.
# But a machine with no call in flight goes back after its idle release (status's idle_release_s, 30 s in the
# thirty-ninth session): that session lost two students ~90 s in, between two polls. Keep a call in flight instead:
# start the background run and wait inside the same call, then the next call at once, waiting in a loop for what it
# needs. But a call that is taken back returns nothing of its $OUT: the fifty-second session's 555-s poll was, about
# 8 minutes in, and every update after the checkpoint the call before it had brought back was lost (and 470
# device-seconds). So make each call short, ~120-180 s (a warm call costs ~3 s more), each copying the run's latest
# checkpoint.pt and progress.csv to $OUT: `JOBS="$JOB:$COPY_TO" POLL_S=150 bash docs/gpu_poll.sh` does that (the
# checkpoint only when it changed since the last poll), and prints "all done" once every run's stage is.
# A poll that waits for the teacher's evaluation must wait for a report newer than $JOB/.teacher_done (e.g. `find
# results/teacher_train/results.md -newer $JOB/.teacher_done`): the tracked tree already holds an older one there.
# After a machine is taken back, resume on the next one from the last checkpoint a poll brought back, carried in as a
# run folder (TEACHER_RESUME=runs/<name> holding checkpoint.pt and progress.csv: the optimiser comes with it).
# Two student-only sessions can share one card (the thirty-sixth session's A/B: 35,700 env-steps/s each at 2048
# worlds, 71,400 together, against 53,300 for one alone, H200): unpack the kernel cache first (WARP_CACHE_TAR left
# unset in both), then start each in the background with its own JOB and COPY_TO, e.g.
#     JOB=/tmp/jobA COPY_TO=/tmp/repoA TEACHER_MIN=0 STUDENT_MIN=13 STUDENT_EXTRA="..." setsid nohup bash docs/gpu_session.sh ... &
#     JOB=/tmp/jobB COPY_TO=/tmp/repoB TEACHER_MIN=0 STUDENT_MIN=13 STUDENT_EXTRA="... --other" setsid nohup bash ... &
# and poll both: each run's files are under its COPY_TO (runs/student/), its log under its JOB.
# Teacher resumes share a card the same way; docs/gpu_arms.sh unpacks the carried package and starts them (the
# fifty-first session's A/B of --desired-kl: three 8192-world resumes of one run folder, 31,500 env-steps/s each,
# 94,600 together against 87,294 for one alone, 77.9 GB together: an H200;
# the fifty-third session's two, 46,500 each, 92,900 together, used 41,699 MiB, so two fit an H100, untried there;
# one alone used 31,379 MiB in the fifty-second session), each with its own JOB,
# COPY_TO and TEACHER_EXTRA, the same TEACHER_RESUME, e.g.
#     JOB=/tmp/jobA COPY_TO=/tmp/repoA TEACHER_RESUME=runs/teacher_s52 TEACHER_MIN=20 TEACHER_EXTRA="--desired-kl 0.004" \
#         TEACHER_EVAL_SEEDS="$(seq -s ' ' 1 7)" UPDATE_BENCH=0 CAPTURE_BENCH=0 PLAIN_BENCH=0 SOLVER_BENCH=0 VIDEO=0 \
#         NOVEL_EVAL=0 setsid nohup bash docs/gpu_session.sh > /tmp/jobA.out 2>&1 &
# then compare their logs with docs/plot_teacher_arms.py and their toss sets with docs/pool_seeds.py --ratio.
# The packages travel in parts (../shared/gpu/README.md), each call carrying the working tree too (64 MiB in all): the
# tracked tree is 31 MiB (32.1 MB, `git ls-files -z | du -cb --files0-from=-`) since the fifty-seventh session's
# docs/shrink_tree.py (palette PNGs, gzipped reports; it was 48 MiB; the fifty-third dropped the per-set PNGs of the
# multi-set result folders), so make the parts 24 MiB (`PART_MB=24 ../shared/gpu/make-bundle`, or re-split: `cat
# part.* | split -b 24M -d -a 1 - piece.`, five pieces; the SHA256 is unchanged), one per call (the kernel cache
# beside the smallest), a run folder's checkpoint.pt and progress.csv (not the whole folder) staged beside them in a
# call of their own (31 + 15 + 2 MiB; the fifty-seventh's 48 + 15 were refused), and .gpu/SHA256 in the call that starts
# the session (docs/gpu_arms.sh's header, which takes the run folder from there). Keep the tree
# small: a multi-set folder's reports need no PNGs. More toss sets of several checkpoints at once, e.g. the novel
# objects' after the runs: docs/gpu_eval_sets.sh (a call brings back at most 8 files of $OUT: it packs every report
# into one).
# The sizes are variables so the same script can be dry-run on a CPU with a few worlds:
#     WORLDS=16 BENCH_WORLDS=8 PLAIN_WORLDS=8 BENCH_STEPS=4 UPDATE_ROWS=64 TEACHER_MIN=1.5 EVAL_ENVS=16 \
#         EVAL_EPISODES=2 bash docs/gpu_session.sh
set -u
JOB=${JOB:-/tmp/job}
WORLDS=${WORLDS:-8192}
BENCH_WORLDS=${BENCH_WORLDS:-8192}
BENCH_STEPS=${BENCH_STEPS:-60}
PLAIN_WORLDS=${PLAIN_WORLDS:-"1024 4096 8192"}  # the random-action benchmark's sizes
TEACHER_MIN=${TEACHER_MIN:-13}  # the run's whole wall clock, env build included (30 device min in all)
TEACHER_EXTRA=${TEACHER_EXTRA:-}  # more train_teacher.py flags
TEACHER_RESUME=${TEACHER_RESUME:-}  # a teacher to continue: a run folder (checkpoint.pt, progress.csv, config.json;
#                                    carried: runs/ is git-ignored) or a checkpoint file, e.g. checkpoints/teacher.pt
#                                    (committed, slimmed: Adam restarts at its saved "lr", or at --lr for one saved before
#                                    that key, as the earlier update-800 one was: TEACHER_EXTRA="--lr <its last lr>";
#                                    its log continues from docs/teacher_progress.csv);
#                                    TEACHER_MIN is then added to the wall clock it has already used
ARM_AB_MIN=${ARM_AB_MIN:-0}  # >0: before the main teacher, two fresh teachers of this many minutes each, joint-space
#                               then palm-space arm actions (--env.arm-action), each evaluated; 0: skip
STUDENT_MIN=${STUDENT_MIN:-0}  # 0: no student this session
STUDENT_RESUME=${STUDENT_RESUME:-}  # a student to continue: a run folder (checkpoint.pt, progress.csv) or a checkpoint
#                                    file, e.g. checkpoints/student.pt (committed, slimmed: both Adams restart, the
#                                    weights, the PPO critic's too, continue; nothing to carry; its log continues from
#                                    docs/student_progress.csv); STUDENT_MIN is added to its time
STUDENT_WORLDS_GIVEN=${STUDENT_WORLDS:+1}  # a resumed student keeps its saved world count unless STUDENT_WORLDS is set
STUDENT_WORLDS=${STUDENT_WORLDS:-2048}
STUDENT_EXTRA=${STUDENT_EXTRA:-}  # more train_student.py flags, e.g. "--epochs 2 --num-minibatches 8" (a resume too)
STUDENT_PX=${STUDENT_PX:-64}  # the student's square depth image (64 or 128: docs/benchmarks.md, "What the student sees")
PROBE_MIN=${PROBE_MIN:-0}  # >0: before the student, docs/student_perception_probe.py --probes PROBE_ENCODERS, this
#                           many training minutes each, on one recording (PROBE_WORLDS x PROBE_STEPS, the committed
#                           student's camera): can 64x64 delayed depth carry the object's position? 0: skip
# (the names: the PROBES table in docs/student_perception_probe.py)
PROBE_ENCODERS=${PROBE_ENCODERS:-"conv blind frame frame_keypoints spatial_softmax"}
PROBE_WORLDS=${PROBE_WORLDS:-512}
PROBE_STEPS=${PROBE_STEPS:-900}
EVAL_ENVS=${EVAL_ENVS:-512}
EVAL_EPISODES=${EVAL_EPISODES:-50}
EVAL_EXTRA=${EVAL_EXTRA:-}  # more evaluate.py flags for every evaluation, e.g. "--bench-tosses none" (no 25 fixed tosses)
CAPTURE_BENCH=${CAPTURE_BENCH:-1}  # 0: skip stage 2 and train with the captured refresh (stage 8 times both, random actions)
SOLVER_BENCH=${SOLVER_BENCH:-1}  # 0: skip stage 7
SOLVER_SETS=${SOLVER_SETS:-"--kernel-profile 10
--collide-every 2 --substeps 8 --physics-dt 0.0025
--substeps 8 --physics-dt 0.0025
--solver-cone pyramidal"}  # stage 7's env.py flag sets, one per line (e.g. SOLVER_SETS=$'--solver-cone pyramidal' for one)
UPDATE_BENCH=${UPDATE_BENCH:-1}  # 0: skip stage 1 and train with the segment RNN pass (measured faster, docs/benchmarks.md)
PLAIN_BENCH=${PLAIN_BENCH:-1}  # 0: skip stage 8
PLAIN_SETS=${PLAIN_SETS:-"--substeps 8 --physics-dt 0.0025"}  # stage 8: more env.py flag sets, one per line, timed with
#   random actions at the largest size after the default (8 substeps of 2.5 ms: the default before the thirty-fourth
#   session, the same 20 ms control step with 33% more solver steps than today's 6 of 3.33 ms); "": none
PLAIN_EAGER=${PLAIN_EAGER:-1}  # 0: skip stage 8's eager-refresh run (PLAIN_WORLDS=8192 PLAIN_EAGER=0: the default and
#                               PLAIN_SETS alone)
VIDEO=${VIDEO:-1}  # 0: no GIF of the teacher's catches
NOVEL_EVAL=${NOVEL_EVAL:-1}  # 0: skip the teacher's evaluation on the novel objects
PRE_EVAL=${PRE_EVAL:-0}  # 1: first of all, the committed checkpoints/teacher.pt on the protocol (results/teacher_pre):
#                           its GPU number then survives a machine taken back later (the tenth session's was, mid-evaluation)
STUDENT_EVAL=${STUDENT_EVAL:-}  # a student checkpoint to evaluate after the teacher (e.g. checkpoints/student.pt)
# more toss sets for the trained student, e.g. "1 2 3" (not 0: the default evaluation's): evaluated at once after it,
# without the 25 benchmark tosses, into results/student_train_seed<S>, then pooled with seed 0's by docs/pool_seeds.py
# (results/student_train_pooled.json): one toss set of 600 moves a rate by several points. Empty: seed 0 alone
STUDENT_EVAL_SEEDS=${STUDENT_EVAL_SEEDS:-}
# the teacher's reports on those toss sets (a glob, from the repository root), e.g.
# "results/s49_seeds_h200/teacher_u1789_seed*" (the committed teacher on GPU seeds 0-15, H200; the update-1448 one
# the student learned from: "results/s45_seeds_h200/teacher_u1448_seed*"): the pooled JSON then
# holds the student's rate as a fraction of the teacher's on the sets both hold ("ratio student / teacher")
STUDENT_RATIO_TO=${STUDENT_RATIO_TO:-}
# the same for the trained teacher: toss sets beside seed 0's (started with its evaluation, all at once) into
# results/teacher_train_seed<S>, pooled into results/teacher_train_pooled.json; TEACHER_RATIO_TO names a reference's
# reports, e.g. "results/s49_seeds_h200/teacher_u1789_seed*" (the committed update-1789 teacher; "ratio teacher /
# reference")
TEACHER_EVAL_SEEDS=${TEACHER_EVAL_SEEDS:-}
TEACHER_RATIO_TO=${TEACHER_RATIO_TO:-}
# TEACHER_EVAL_S: the trained teacher's (seed 0) evaluation time cap in s; 240, or 480 beside TEACHER_EVAL_SEEDS' sets
if [ -z "${TEACHER_EVAL_S:-}" ] && [ -n "$TEACHER_EVAL_SEEDS" ]; then TEACHER_EVAL_S=480; fi  # the card is shared then
TEACHER_EVAL_S=${TEACHER_EVAL_S:-240}
mkdir -p "$JOB" && touch "$JOB/.started"  # docs/gpu_poll.sh brings back the reports written after it
export PYTHONUNBUFFERED=1
ORIG=$PWD
if [ -n "${COPY_TO:-}" ]; then  # run from a private copy, so that a re-synced working tree cannot change later stages
    rm -rf "$COPY_TO" && mkdir -p "$COPY_TO" && tar c --exclude=./.gpu --exclude=./runs . | tar x -C "$COPY_TO" && cd "$COPY_TO"
fi
REPO=$PWD
log() { pack; echo "=== $(date +%T) $*" | tee -a "$JOB/log.txt"; echo "$*" > "$JOB/STAGE"; }
pack() {  # every small result so far in one file, refreshed at each stage
    cp runs/teacher/progress.csv runs/teacher/learning_curve.png runs/teacher/config.json "$JOB/" 2>/dev/null
    cp runs/student/progress.csv "$JOB/student_progress.csv" 2>/dev/null
    (cd "$JOB" && tar czf results.tar.gz --ignore-failed-read log.txt update_bench.jsonl env_bench.jsonl progress.csv \
        learning_curve.png config.json student_progress.csv progress_joint.csv progress_palm.csv modules.txt solver_warnings.txt -C "$REPO" results \
        2>/dev/null)  # results/ holds the .md copies too
}
# Warp's per-module load lines ("... (compiled)" or "(cached)": what the kernel cache saved) go to modules.txt, and
# MuJoCo-Warp's per-step solver prints (njmax overflow, counted in perf/solver_overflows; the iteration cap's, now
# switched off in scene.py and counted in perf/solver_unconverged) to solver_warnings.txt: 864 of them in 7 minutes
# buried the log in the eighth session
SOLVER_PRINTS='overflow - please increase\|iterations limit reached'
run() { "$@" 2>&1 | grep -v --line-buffered -e '^To disable the print warning' \
    | tee >(grep --line-buffered '^Module ' >> "$JOB/modules.txt") >(grep --line-buffered "$SOLVER_PRINTS" \
        >> "$JOB/solver_warnings.txt") | grep -v --line-buffered -e '^Module ' -e "$SOLVER_PRINTS" >> "$JOB/log.txt"; }
env_bench() {  # env_bench SECONDS FLAGS...: python env.py --bench, its JSON rows appended to env_bench.jsonl
    local limit=$1; shift
    timeout "$limit" python3 env.py --bench --steps "$BENCH_STEPS" "$@" 2>>"$JOB/log.txt" | grep '^{' \
        | tee -a "$JOB/log.txt" >> "$JOB/env_bench.jsonl"
}
env_bench_each() {  # env_bench_each SECONDS SETS FLAGS...: one env_bench per non-empty line of SETS, FLAGS then that line
    local limit=$1 sets=$2; shift 2
    while IFS= read -r set; do [ -n "$set" ] && env_bench "$limit" "$@" $set; done <<< "$sets"
}
resume_from() {  # resume_from SRC RUN MORE COMMITTED LOG FILE...: into RUN, a run folder's FILEs or a checkpoint file
    # (the committed COMMITTED's log is LOG); prints the --max-minutes that gives MORE minutes beyond the time it used
    local src=$1 run=$2 more=$3 committed=$4 log_csv=$5; shift 5
    mkdir -p "$run"
    # (a folder's optional files may be missing: the checkpoint holds the config; a missing checkpoint fails below)
    if [ -d "$ORIG/$src" ]; then for f in "$@"; do if [ -e "$ORIG/$src/$f" ]; then cp "$ORIG/$src/$f" "$run/"; fi; done
    else cp "$ORIG/$src" "$run/checkpoint.pt"; [ "$src" = "$committed" ] && cp "$log_csv" "$run/progress.csv"; fi
    python3 -c "from models import load_checkpoint; print(load_checkpoint('$run/checkpoint.pt', 'cpu', ('wall_s',))['wall_s'] / 60 + $more)"
}
pack_cache() {  # the CUDA binaries of Warp's kernel cache (no CPU objects or sources) as $JOB/warp_cache.part.NN, 15 MiB
    # each (the next session's WARP_CACHE_TAR names them all: "$PWD/.gpu/warp_cache.part.*")
    (cd "$HOME/.cache" && find warp \( -name '*.cubin' -o -name '*.ptx' -o -name '*.meta' -o -path '*/lto/*' \) -type f \
        | tar -cf - -T - 2>/dev/null) | xz -T0 -3 > "$JOB/warp_cache.tar.xz.tmp" && rm -f "$JOB"/warp_cache.part.* && \
        split -b 15m -d "$JOB/warp_cache.tar.xz.tmp" "$JOB/warp_cache.part." && mv "$JOB/warp_cache.tar.xz.tmp" "$JOB/warp_cache.tar.xz" \
        && ls -l "$JOB"/warp_cache.* >> "$JOB/log.txt"
}
lines() { (cat "$1" 2>/dev/null || true) | wc -l; }
pack_cache_after_first_update() {  # in the background: once the teacher's CSV gains a row every training kernel has
    # loaded, so pack the cache then, not only at stage 6 (the eighth session's machine was taken back before it).
    # Stops waiting when $JOB/.teacher_done appears (the run is over), packing then if the run logged an update.
    local csv=$1 rows; rows=$(lines "$csv")
    [ "$rows" -lt 1 ] && rows=1  # a new run's CSV starts as its header line alone
    while [ "$(lines "$csv")" -le "$rows" ] && [ ! -e "$JOB/.teacher_done" ]; do sleep 5; done
    [ "$(lines "$csv")" -gt "$rows" ] || return 0
    pack_cache; echo "=== $(date +%T) kernel cache packed after the first update" >> "$JOB/log.txt"
}
protocol_eval() {  # protocol_eval SECONDS FLAGS...: evaluate.py at the protocol's size (EVAL_ENVS worlds, EVAL_EPISODES
    # episodes per object), logged through run
    local limit=$1; shift
    # shellcheck disable=SC2086  # EVAL_EXTRA: several flags, split on spaces
    run timeout "$limit" python3 evaluate.py --num-envs "$EVAL_ENVS" --episodes-per-object "$EVAL_EPISODES" "$@" $EVAL_EXTRA
}
faster() {  # faster FILE KEY: 1 when the last JSON line of FILE beats the one before it on KEY by more than 5%
    python3 - "$@" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.startswith("{")]
k = sys.argv[2]
print(int(len(rows) >= 2 and rows[-1][k] < 0.95 * rows[-2][k]))
EOF
}

toss_sets_start() {  # toss_sets_start WHO SEEDS FLAGS...: evaluate.py FLAGS on each toss set of SEEDS at once, in the
    # background, without the 25 benchmark tosses, into results/WHO_train_seed<S>; their pids in $toss_set_pids
    local who=$1 seeds=$2 s; shift 2
    toss_set_pids=""
    for s in $seeds; do
        protocol_eval 300 --seed "$s" --bench-tosses none "$@" --out "results/${who}_train_seed$s" &
        toss_set_pids="$toss_set_pids $!"
    done
}
toss_sets_pool() {  # toss_sets_pool WHO SEEDS RATIO_TO REF: wait for toss_sets_start's evaluations, log each set's rate,
    # pool them with seed 0's (results/WHO_train) into results/WHO_train_pooled.json, with WHO's rate as a fraction of
    # REF's on the sets both hold where RATIO_TO (a glob) names REF's reports
    local who=$1 seeds=$2 ratio_to=$3 ref=$4 s ratio_args=""
    # shellcheck disable=SC2086  # pids: one per seed
    wait $toss_set_pids
    for s in $seeds; do { grep -h "Success:" "results/${who}_train_seed$s/results.md" \
        || echo "no report"; } 2>&1 | sed "s/^/seed $s: /" >> "$JOB/log.txt"; done
    if [ -n "$ratio_to" ]; then  # report folders or results.json files only: the fifty-fourth session's glob also
        # caught a .md beside the folders, and pool_seeds.py refused the whole pooling (tracked reports are gzipped:
        # docs/shrink_tree.py)
        local reports="" p
        # shellcheck disable=SC2086  # a glob (or several), expanded here
        for p in $ratio_to; do
            if [ -f "$p/results.json" ] || [ -f "$p/results.json.gz" ] \
                || { [ -f "$p" ] && case $(basename "$p") in results.json|results.json.gz) true;; *) false;; esac; }; then
                reports="$reports $p"
            else
                echo "RATIO_TO: $p is not a report (a folder holding results.json or results.json.gz, or that file): left out" >> "$JOB/log.txt"
            fi
        done
        [ -n "$reports" ] && ratio_args="--policy $ref$reports --ratio $who $ref"
    fi
    # shellcheck disable=SC2046,SC2086  # one report folder per seed; ratio_args: words
    run python3 docs/pool_seeds.py --out "results/${who}_train_pooled.json" --policy "$who" "results/${who}_train" \
        $(for s in $seeds; do echo "results/${who}_train_seed$s"; done) $ratio_args
}

# WARP_CACHE_TAR: an absolute path (the private copy leaves .gpu/ out), e.g. $PWD/.gpu/warp_cache.part.00 carried in:
# stage 6's pack of an earlier GPU session, or `python docs/warp_aot.py --out .gpu/warp_cache.part.00` made on a CPU
# WARP_CACHE_TAR may name several parts ("$PWD/.gpu/warp_cache.part.*": a glob, unquoted here), unpacked as one archive
if [ -n "${WARP_CACHE_TAR:-}" ] && ls $WARP_CACHE_TAR > /dev/null 2>&1; then  # a kernel cache from an earlier session
    mkdir -p "$HOME/.cache" && cat $WARP_CACHE_TAR | xz -d | tar x -C "$HOME/.cache"  # (same warp, same sm_90): skips
fi  # the cold compile
log "start"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv >> "$JOB/log.txt" 2>&1
python3 -c 'import warp, newton, torch; print("warp", warp.__version__, "newton", newton.__version__, "torch", torch.__version__)' >> "$JOB/log.txt" 2>&1

if [ "$PRE_EVAL" = 1 ]; then
    log "before training: the committed teacher on the protocol (training objects)"
    protocol_eval 300 --checkpoint checkpoints/teacher.pt --out results/teacher_pre
    pack  # results.tar.gz holds it from now on
fi

if [ "$UPDATE_BENCH" = 1 ]; then
    log "PPO update network pass: step loop vs segments"
    timeout 120 python3 models.py --bench --rows "${UPDATE_ROWS:-2048}" 2>>"$JOB/log.txt" | tee -a "$JOB/log.txt" > "$JOB/update_bench.jsonl"
    # explicit flags either way: a resumed run's saved config would otherwise keep its old setting
    if [ "$(faster "$JOB/update_bench.jsonl" ms_per_minibatch)" = 1 ]; then TEACHER_EXTRA="$TEACHER_EXTRA --model.rnn-segments"
    else TEACHER_EXTRA="$TEACHER_EXTRA --no-model.rnn-segments"; fi
else
    TEACHER_EXTRA="$TEACHER_EXTRA --model.rnn-segments"  # 13.7 vs 40.1 ms per minibatch on an H200 (docs/benchmarks.md)
fi

if [ "$CAPTURE_BENCH" = 1 ]; then
    log "env benchmark under the committed teacher: worlds $BENCH_WORLDS, eager then captured refresh"
    for extra in "--no-capture-refresh" "--capture-refresh"; do
        env_bench 420 --worlds $BENCH_WORLDS --policy checkpoints/teacher.pt $extra
    done
    if [ "$(faster "$JOB/env_bench.jsonl" ms_per_step)" = 1 ]; then TEACHER_EXTRA="$TEACHER_EXTRA --env.capture-refresh"
    else TEACHER_EXTRA="$TEACHER_EXTRA --no-env.capture-refresh"; fi
else
    TEACHER_EXTRA="$TEACHER_EXTRA --env.capture-refresh"  # the default since the H200 measurement (docs/benchmarks.md)
fi
if [ "$TEACHER_MIN" != 0 ] || [ "$ARM_AB_MIN" != 0 ]; then  # (a student-only session trains no teacher)
    echo "teacher flags chosen by measurement:$TEACHER_EXTRA" | tee -a "$JOB/log.txt"
fi

if [ "$ARM_AB_MIN" != 0 ]; then
    for arm in joint palm; do
        log "arm action A/B: $arm, $WORLDS worlds, $ARM_AB_MIN min from scratch"
        run timeout $(python3 -c "print(int($ARM_AB_MIN*60+120))") python3 train_teacher.py --name "teacher_$arm" \
            --num-envs "$WORLDS" --max-minutes "$ARM_AB_MIN" --checkpoint-every 20 --bench-every 20 $TEACHER_EXTRA \
            --env.arm-action "$arm"
        cp "runs/teacher_$arm/progress.csv" "$JOB/progress_$arm.csv" 2>/dev/null
        cp "runs/teacher_$arm/checkpoint.pt" "$JOB/checkpoint_$arm.pt" 2>/dev/null
        EVAL_EPISODES=${AB_EVAL_EPISODES:-20} protocol_eval 240 --checkpoint "runs/teacher_$arm/checkpoint.pt" \
            --out "results/teacher_$arm"
    done
fi

if [ "$TEACHER_MIN" != 0 ]; then
log "teacher training: $WORLDS worlds, $TEACHER_MIN min${TEACHER_RESUME:+, resuming $TEACHER_RESUME}"
[ -n "$TEACHER_RESUME" ] && budget_min=$(resume_from "$TEACHER_RESUME" runs/teacher "$TEACHER_MIN" checkpoints/teacher.pt \
    docs/teacher_progress.csv checkpoint.pt progress.csv config.json)
rm -f "$JOB/.teacher_done"; pack_cache_after_first_update runs/teacher/progress.csv &
cache_watcher=$!
if [ -n "$TEACHER_RESUME" ]; then
    run timeout $(python3 -c "print(int($TEACHER_MIN*60+120))") python3 train_teacher.py --resume runs/teacher/checkpoint.pt \
        --max-minutes "$budget_min" --checkpoint-every 20 --bench-every 20 $TEACHER_EXTRA
else
    run timeout $(python3 -c "print(int($TEACHER_MIN*60+120))") python3 train_teacher.py --name teacher --num-envs "$WORLDS" \
        --max-minutes "$TEACHER_MIN" --checkpoint-every 20 --bench-every 20 $TEACHER_EXTRA
fi
touch "$JOB/.teacher_done"; wait $cache_watcher  # (packed by now, unless the run logged no update)
# the committed teacher: the latest checkpoint without optimiser and RNG state (what evaluation and the student need)
python3 - <<'EOF' >> "$JOB/log.txt" 2>&1
from models import load_checkpoint, save_checkpoint
import os
payload = load_checkpoint("runs/teacher/checkpoint.pt", "cpu", ("format", "agent", "model", "env"))
os.makedirs("checkpoints", exist_ok=True)
save_checkpoint("checkpoints/teacher.pt", {k: v for k, v in payload.items() if k not in ("optimizer", "rng")})
print("checkpoints/teacher.pt", os.path.getsize("checkpoints/teacher.pt"), "bytes")
EOF
cp checkpoints/teacher.pt "$JOB/" 2>/dev/null; cp runs/teacher/checkpoint.pt "$JOB/teacher_full.pt" 2>/dev/null

log "teacher evaluation: training objects${TEACHER_EVAL_SEEDS:+, with toss sets $TEACHER_EVAL_SEEDS at once}"
[ -n "$TEACHER_EVAL_SEEDS" ] && toss_sets_start teacher "$TEACHER_EVAL_SEEDS" --checkpoint checkpoints/teacher.pt
protocol_eval "$TEACHER_EVAL_S" --checkpoint checkpoints/teacher.pt --out results/teacher_train \
    $([ "$VIDEO" = 1 ] && echo --video results/teacher_train/catches.gif)
cp results/teacher_train/results.md results/teacher_train.md 2>/dev/null  # the report the README links
if [ -n "$TEACHER_EVAL_SEEDS" ]; then
    log "teacher evaluation: toss sets $TEACHER_EVAL_SEEDS, pooled with seed 0's"
    toss_sets_pool teacher "$TEACHER_EVAL_SEEDS" "$TEACHER_RATIO_TO" reference
fi
if [ "$NOVEL_EVAL" = 1 ]; then
    log "teacher evaluation: novel objects"
    protocol_eval 240 --checkpoint checkpoints/teacher.pt --novel --out results/teacher_novel
    cp results/teacher_novel/results.md results/teacher_novel.md 2>/dev/null
fi
fi  # TEACHER_MIN

if [ "$PROBE_MIN" != 0 ]; then  # one process: the recording is made once and kept in memory for every probe
    n_probes=$(echo $PROBE_ENCODERS | wc -w)
    log "perception probe: $PROBE_ENCODERS, $PROBE_WORLDS worlds x $PROBE_STEPS steps, $PROBE_MIN min of training each"
    # shellcheck disable=SC2086  # PROBE_ENCODERS: several names, split on spaces
    run timeout $(python3 -c "print(int($n_probes*($PROBE_MIN*60+60)+300))") python3 docs/student_perception_probe.py \
        --worlds "$PROBE_WORLDS" --held-out $((PROBE_WORLDS / 8)) --steps "$PROBE_STEPS" \
        --train-minutes "$PROBE_MIN" --batch-chunks 256 --probes $PROBE_ENCODERS
fi

if [ "$STUDENT_MIN" != 0 ]; then
    if [ -n "$STUDENT_RESUME" ]; then  # the saved config keeps its resolution, teacher and (unless given) worlds
        log "student distillation: resuming $STUDENT_RESUME (its saved depth size; worlds: $([ -n "$STUDENT_WORLDS_GIVEN" ] && echo "$STUDENT_WORLDS" || echo saved)), $STUDENT_MIN min"
        budget_min=$(resume_from "$STUDENT_RESUME" runs/student "$STUDENT_MIN" checkpoints/student.pt \
            docs/student_progress.csv checkpoint.pt progress.csv)
        run timeout $(python3 -c "print(int($STUDENT_MIN*60+180))") python3 train_student.py \
            --resume runs/student/checkpoint.pt --max-minutes "$budget_min" \
            ${STUDENT_WORLDS_GIVEN:+--num-envs $STUDENT_WORLDS} $STUDENT_EXTRA
    else
        log "student distillation: $STUDENT_WORLDS worlds, ${STUDENT_PX}x$STUDENT_PX depth, $STUDENT_MIN min"
        run timeout $(python3 -c "print(int($STUDENT_MIN*60+180))") python3 train_student.py --name student \
            --teacher checkpoints/teacher.pt --num-envs "$STUDENT_WORLDS" --max-minutes "$STUDENT_MIN" \
            --depth-width "$STUDENT_PX" --depth-height "$STUDENT_PX" $STUDENT_EXTRA
    fi
    cp runs/student/checkpoint.pt "$JOB/student.pt" 2>/dev/null
    # and its committed form, without the Adam moments (a PPO student's file is 16 MB with them, 5.5 MB without)
    python3 -c "import train_student as ts; print(ts.slim_checkpoint('runs/student/checkpoint.pt', '$JOB/student_slim.pt'))" \
        >> "$JOB/log.txt" 2>&1
    log "student evaluation: training objects"
    protocol_eval 240 --policy student --checkpoint runs/student/checkpoint.pt --out results/student_train
    cp results/student_train/results.md results/student_train.md 2>/dev/null
    if [ -n "$STUDENT_EVAL_SEEDS" ]; then  # all at once (eight 512-world ones took 62 s on an H100)
        log "student evaluation: toss sets $STUDENT_EVAL_SEEDS at once, pooled with seed 0's"
        toss_sets_start student "$STUDENT_EVAL_SEEDS" --policy student --checkpoint runs/student/checkpoint.pt
        toss_sets_pool student "$STUDENT_EVAL_SEEDS" "$STUDENT_RATIO_TO" teacher
    fi
fi

# the kernel cache, for the next session (WARP_CACHE_TAR): the first process of this one spent ~4 min compiling.
# Packed before the benchmarks, so that a session whose device time runs out still keeps it.
pack_cache

if [ -n "$STUDENT_EVAL" ]; then
    log "student evaluation: $STUDENT_EVAL on training objects"
    protocol_eval 300 --policy student --checkpoint "$ORIG/$STUDENT_EVAL" --out results/student_train
    cp results/student_train/results.md results/student_train.md 2>/dev/null
fi

if [ "$SOLVER_BENCH" = 1 ]; then
    # (10 solver / 8 line-search iterations: measured in the seventh session, +3%, docs/benchmarks.md)
    log "physics settings under the trained teacher: $(echo "$SOLVER_SETS" | paste -sd ';')"
    # the default also times every Warp kernel over 10 uncaptured steps afterwards (top_kernels: where physics goes)
    env_bench_each 200 "$SOLVER_SETS" --worlds $BENCH_WORLDS --policy checkpoints/teacher.pt
fi
if [ "$PLAIN_BENCH" = 1 ]; then
    log "env benchmark with random actions (issue 3's three sizes on one card), then the largest with the eager refresh and each PLAIN_SETS line"
    env_bench 300 --worlds $PLAIN_WORLDS
    [ "$PLAIN_EAGER" = 1 ] && env_bench 200 --worlds "${PLAIN_WORLDS##* }" --no-capture-refresh
    env_bench_each 200 "$PLAIN_SETS" --worlds "${PLAIN_WORLDS##* }"
fi
log "done"
