#!/usr/bin/env bash
# The call that starts a GPU session's teacher arms on a lent machine: check and unpack the package pieces and the
# kernel cache, copy the tree (and the run folder to resume) aside, start one docs/gpu_session.sh per arm in the
# background, 20 s apart, and poll once. What the fifty-third to fifty-fifth sessions each wrote by hand (the
# fifty-fifth's first try stopped at the check: .gpu/SHA256 was not carried).
#
# Before it, one call per piece (a call carries 64 MiB with the tree: 48 MiB in the fifty-sixth session, 31 MiB
# after the fifty-seventh's docs/shrink_tree.py; five 24-MiB pieces): mkdir -p /tmp/gpu && cp .gpu/p57/piece.N
# /tmp/gpu/ (carry [".gpu/p57/piece.N"]), the kernel cache with the smallest piece the same way (cp
# .gpu/warp_cache.part.00 /tmp/gpu/), and the run folder to resume staged in a call of its own (with the tree at 48
# MiB, tree, checkpoint and log exceeded the 64 MiB in the fifty-sixth and fifty-seventh sessions, and in the
# fifty-seventh tree and 15-MB checkpoint alone did too, so it resumed the slimmed checkpoints/teacher.pt; now 31 +
# 15 + 2 MiB; 33 + 15 + 2 in the fifty-ninth and sixtieth):
#     mkdir -p /tmp/gpu/runs/teacher_s60_B && cp runs/teacher_s60_B/checkpoint.pt runs/teacher_s60_B/progress.csv \
#         /tmp/gpu/runs/teacher_s60_B/
# (carry ["runs/teacher_s60_B/checkpoint.pt", "runs/teacher_s60_B/progress.csv"]: one call in the fifty-eighth to
# sixtieth sessions; if refused, one call per file, each copying its one file). Then,
# carrying .gpu/SHA256 (carry [".gpu/SHA256"]; the run folder is taken from the tree if there, else from /tmp/gpu):
#     ARMS="A:--warmup-rollouts 3 B:--gamma 0.998 --warmup-rollouts 3" TEACHER_RESUME=runs/teacher_s60_B \
#         TEACHER_MIN=17 TEACHER_RATIO_TO="results/s60_gamma_h200/B_u3280_seed*" bash docs/gpu_arms.sh
# (not through a pipe before the fifty-sixth session's fix: a piped call waited for its arms)
# then polls back to back: JOBS="/tmp/jobA:/tmp/repoA /tmp/jobB:/tmp/repoB" POLL_S=150 bash docs/gpu_poll.sh
# (PYTHONPATH is not needed there), and the novel objects' sets with docs/gpu_eval_sets.sh (PYTHONPATH=$SITE).
#
# ARMS: NAME:FLAGS per arm, separated by spaces, each arm's train_teacher.py flags after its colon with their own
# spaces kept, e.g. "A: B:--entropy-coef 0.005" (A the recipe as saved). Each arm's JOB is /tmp/job<NAME>, its private
# copy /tmp/repo<NAME> (JOB_ROOT changes /tmp). Every gpu_session.sh setting passes through; the ones an arm A/B wants
# default here: TEACHER_EVAL_SEEDS "1 2 3 4 5 6 7", EVAL_EXTRA "--paired-tosses", the benchmarks, GIF and novel
# evaluation off. Checked before anything starts: the pieces' SHA256, TEACHER_RESUME's checkpoint, each arm's name.
# SITE (/tmp/site) and PIECES (/tmp/gpu) are variables so that tests/test_gpu_arms.py runs it on the CPU; DRY_RUN=1
# does everything but start the arms and poll, and prints each arm's command.
set -u
SITE=${SITE:-/tmp/site}
PIECES=${PIECES:-/tmp/gpu}
JOB_ROOT=${JOB_ROOT:-/tmp}
ARMS=${ARMS:-"A:"}
ARM_GAP_S=${ARM_GAP_S:-20}  # between two arms' starts: their env builds do not overlap at the very start
POLL_S=${POLL_S:-90}
fail() { echo "gpu_arms: $*" >&2; exit 2; }

# one arm per "NAME:" (a name: letters and digits), its flags up to the next one
names=() flags=()
for word in $ARMS; do
    if [[ $word =~ ^([A-Za-z0-9]+):(.*)$ ]]; then names+=("${BASH_REMATCH[1]}") flags+=("${BASH_REMATCH[2]}")
    elif [ ${#names[@]} -gt 0 ]; then flags[-1]="${flags[-1]} $word"
    else fail "ARMS must start with NAME: (e.g. \"A: B:--entropy-coef 0.005\"), got: $ARMS"; fi
done
[ ${#names[@]} -ge 1 ] || fail "ARMS names no arm"
[ "$(printf '%s\n' "${names[@]}" | sort -u | wc -l)" = ${#names[@]} ] || fail "two arms share a name: $ARMS"
resume=${TEACHER_RESUME:-}
resume_from=.  # where the run folder is: in this call's tree, or staged beside the pieces by an earlier call
if [ -n "$resume" ]; then
    ckpt=$resume; [ "${resume%.pt}" = "$resume" ] && ckpt=$resume/checkpoint.pt  # a run folder, else a checkpoint file
    if [ ! -f "$ckpt" ] && [ -f "$PIECES/$ckpt" ]; then resume_from=$PIECES; fi
    [ -f "$resume_from/$ckpt" ] || fail "TEACHER_RESUME=$resume: no $ckpt here or in $PIECES (carry the run folder's \
checkpoint.pt and progress.csv, in this call or staged in an earlier one: mkdir -p $PIECES/$resume && cp $resume/* $PIECES/$resume/)"
fi

if [ -e "$SITE/.unpacked" ]; then echo "package already unpacked in $SITE"
else
    [ -f .gpu/SHA256 ] || fail ".gpu/SHA256 not here: carry it in this call"
    ls "$PIECES"/piece.* > /dev/null 2>&1 || fail "no $PIECES/piece.*: carry the pieces first, one per call"
    sum=$(cat "$PIECES"/piece.* | sha256sum | cut -d' ' -f1)
    [ "$sum" = "$(cat .gpu/SHA256)" ] || fail "the pieces' SHA256 differs from .gpu/SHA256: $PIECES holds $(cd "$PIECES" && echo piece.*)"
    t0=$(date +%s)
    rm -rf "$SITE.part" && mkdir -p "$SITE.part" && cat "$PIECES"/piece.* | xz -d | tar x -C "$SITE.part" \
        && touch "$SITE.part/.unpacked" && rm -rf "$SITE" && mv "$SITE.part" "$SITE" || fail "unpacking the pieces failed"
    echo "package unpacked in $(( $(date +%s) - t0 )) s"
fi
export PYTHONPATH=$SITE${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
python3 -c 'import warp, newton, torch; print("warp", warp.__version__, "newton", newton.__version__, "torch", torch.__version__)' \
    || fail "the package does not import"
# the kernel cache: carried in this call (.gpu/), or copied beside the pieces in an earlier one (the launch call's
# carry passes 64 MiB once the tree, the checkpoint, its log and the cache together do)
cache=""
for dir in .gpu "$PIECES"; do ls "$dir"/warp_cache.part.* > /dev/null 2>&1 && { cache=$dir; break; }; done
if [ -n "$cache" ]; then
    mkdir -p "$HOME/.cache" && cat "$cache"/warp_cache.part.* | xz -d | tar x -C "$HOME/.cache" \
        && echo "kernel cache unpacked (from $cache)" || fail "unpacking the kernel cache from $cache failed"
else echo "no kernel cache carried (.gpu/ or $PIECES): the first update waits for the kernels to compile"; fi
command -v nvidia-smi > /dev/null && nvidia-smi --query-gpu=name,memory.total,memory.used --format=csv,noheader

# the arms run from a copy of this tree (the next call's tree replaces this one), the run folder to resume included
base=$JOB_ROOT/repoP
rm -rf "$base" && mkdir -p "$base" && tar c --exclude=./.gpu --exclude=./runs . | tar x -C "$base" || fail "copying the tree"
if [ -n "$resume" ] && [ "${resume#runs/}" != "$resume" ]; then
    mkdir -p "$base/$(dirname "$resume")" && cp -r "$resume_from/$resume" "$base/$resume" || fail "copying the run folder"
    echo "run folder $resume from $resume_from"
fi
jobs_arg=""
for i in "${!names[@]}"; do
    n=${names[$i]}
    cmd=(env JOB="$JOB_ROOT/job$n" COPY_TO="$JOB_ROOT/repo$n" TEACHER_EXTRA="${flags[$i]# }"
         TEACHER_EVAL_SEEDS="${TEACHER_EVAL_SEEDS-1 2 3 4 5 6 7}" EVAL_EXTRA="${EVAL_EXTRA---paired-tosses}"
         UPDATE_BENCH="${UPDATE_BENCH:-0}" CAPTURE_BENCH="${CAPTURE_BENCH:-0}" PLAIN_BENCH="${PLAIN_BENCH:-0}"
         SOLVER_BENCH="${SOLVER_BENCH:-0}" VIDEO="${VIDEO:-0}" NOVEL_EVAL="${NOVEL_EVAL:-0}" bash docs/gpu_session.sh)
    if [ "${DRY_RUN:-0}" = 1 ]; then echo "arm $n (dry run, in $base): $(printf '%q ' "${cmd[@]}")"; continue; fi
    [ "$i" -gt 0 ] && sleep "$ARM_GAP_S"
    # the redirections on the subshell, not on the command inside: a backgrounded "cd && cmd" list is a subshell of
    # its own holding this script's stdout until the arm ends, so a caller that reads that stdout through a pipe
    # ("| tail") waited for the arms (the fifty-sixth session's starting call ran into its 300-s limit so)
    (cd "$base" && setsid nohup "${cmd[@]}" &) > "$JOB_ROOT/job$n.out" 2>&1 < /dev/null
    echo "arm $n started: TEACHER_EXTRA=\"${flags[$i]# }\", JOB=$JOB_ROOT/job$n"
    jobs_arg="$jobs_arg $JOB_ROOT/job$n:$JOB_ROOT/repo$n"
done
[ "${DRY_RUN:-0}" = 1 ] && exit 0
sleep 3
if [ -n "${OUT:-}" ]; then JOBS="${jobs_arg# }" POLL_S="$POLL_S" bash docs/gpu_poll.sh
else echo "no OUT: not polling (JOBS=\"${jobs_arg# }\")"; fi
