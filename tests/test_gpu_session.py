"""docs/gpu_session.sh, the procedure every GPU session runs, dry-run on the CPU with a few worlds.

A GPU session is scarce (30 device-minutes, starts that fail) and a broken stage costs the whole of it, so the
resume-and-evaluate path it uses is run here end to end: the committed teacher evaluated first (PRE_EVAL), then
resumed for two updates, the kernel cache packed once the first of them is logged, the slimmed checkpoint and the
evaluation written.
"""

import csv
import json
import os
import shutil
import subprocess
import tarfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# every stage a dry run leaves out: the benchmarks, the GIF and the novel-object evaluation
STAGES_OFF = dict(UPDATE_BENCH="0", CAPTURE_BENCH="0", PLAIN_BENCH="0", SOLVER_BENCH="0", VIDEO="0", NOVEL_EVAL="0")


def run_session(tmp_path, **settings) -> tuple:
    """docs/gpu_session.sh with STAGES_OFF, a 12-world, 1-episode evaluation and `settings`; returns (job folder,
    private copy, log text) once it has exited 0. (12 worlds: the evaluation throws the 12 objects in turn, so all 12
    counted episodes start at once; 40 s on 2 CPU cores.)"""
    job, copy = tmp_path / "job", tmp_path / "repo"
    env = dict(os.environ, JOB=str(job), COPY_TO=str(copy), EVAL_ENVS="12", EVAL_EPISODES="1", **STAGES_OFF,
               **settings)
    done = subprocess.run(["bash", "docs/gpu_session.sh"], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=900)
    log = (job / "log.txt").read_text()
    assert done.returncode == 0, log[-3000:]
    return job, copy, log


def logged_updates(csv_path) -> list[int]:
    with open(csv_path, newline="") as f:
        return [int(float(r["update"])) for r in csv.DictReader(f)]


@pytest.mark.skipif(shutil.which("xz") is None, reason="the script packs its results with xz")
def test_teacher_resume_packs_cache_and_evaluates(tmp_path):
    from models import load_checkpoint

    committed = os.path.join(ROOT, "checkpoints/teacher.pt")
    first = load_checkpoint(committed, "cpu", ("update",))["update"]
    committed_bytes = open(committed, "rb").read()
    # both evaluations without the 25 benchmark tosses (26 s each on 2 cores): the student's dry run keeps them
    # a second toss set, pooled with seed 0's and paired with the committed teacher's own seed-0 report (PRE_EVAL)
    job, copy, log = run_session(tmp_path, TEACHER_RESUME="checkpoints/teacher.pt", TEACHER_MIN="8", PRE_EVAL="1",
                                 TEACHER_EXTRA=f"--device cpu --num-envs 4 --num-minibatches 2 --max-updates {first + 2}",
                                 EVAL_EXTRA="--bench-tosses none", TEACHER_EVAL_SEEDS="1",
                                 TEACHER_RATIO_TO="results/teacher_pr? results/teacher_train.md "
                                                  "results/s57_contacts_ab_h100/newc_u3046_seed5")

    # the run continued the committed teacher's counters and log, and was slimmed into the private copy
    updates = logged_updates(copy / "runs/teacher/progress.csv")
    assert updates[-3:] == [first, first + 1, first + 2], updates[-5:]
    slim = load_checkpoint(str(copy / "checkpoints/teacher.pt"), "cpu", ("update",))
    assert slim["update"] == first + 2 and "optimizer" not in slim
    # the kernel cache was packed after the first new update, before the evaluation stage began
    packed, evaluation = log.index("kernel cache packed after the first update"), log.index("teacher evaluation")
    assert packed < evaluation
    assert (job / "warp_cache.part.00").stat().st_size > 0
    assert "Success:" in (copy / "results/teacher_train/results.md").read_text()
    assert "benchmark" not in json.load(open(copy / "results/teacher_train/results.json"))  # EVAL_EXTRA reached it
    # TEACHER_EVAL_SEEDS: seed 1 beside seed 0, pooled (12 throws each); the ratio pairs the sets both policies hold
    assert json.load(open(copy / "results/teacher_train_seed1/results.json"))["meta"]["seed"] == 1
    pooled = json.load(open(copy / "results/teacher_train_pooled.json"))
    assert set(pooled["teacher"]["per_seed"]) == {"0", "1"} and pooled["teacher"]["episodes"] == 24
    assert pooled["ratio teacher / reference"]["sets"] == 1 and "seed 1: **Success:" in log
    # a RATIO_TO entry that is not a report is left out with a line in the log, not the whole pooling refused
    assert "RATIO_TO: results/teacher_train.md is not a report" in log
    # a tracked report, gzipped by docs/shrink_tree.py (results.json.gz), is a report too: pooled with the reference
    assert "newc_u3046_seed5 is not a report" not in log
    assert set(pooled["reference"]["per_seed"]) == {"0", "5"}
    # the committed teacher was evaluated before any training, and its report is in the packed results from then on
    pre, training = log.index("before training: the committed teacher on the protocol"), log.index("teacher training")
    assert pre < training
    assert json.load(open(copy / "results/teacher_pre/results.json"))["meta"]["checkpoint"] == "checkpoints/teacher.pt"
    with tarfile.open(job / "results.tar.gz") as packed_results:
        assert "results/teacher_pre/results.md" in packed_results.getnames()
    # the committed checkpoint itself was left alone: the script slims into its private copy
    assert open(committed, "rb").read() == committed_bytes


@pytest.mark.skipif(shutil.which("xz") is None, reason="the script packs its results with xz")
def test_student_resume_with_newer_teacher_trains_and_evaluates(tmp_path):
    """The student-only session (TEACHER_MIN=0, STUDENT_RESUME): the perception probe (both encoders, the blind
    control, the per-frame nets), then the committed student (one saved with an older teacher would too) continues
    its counters and log under the committed teacher's curricula, and is evaluated on two toss sets, pooled."""
    from models import load_checkpoint

    committed = os.path.join(ROOT, "checkpoints/student.pt")
    first = load_checkpoint(committed, "cpu", ("update",))["update"]
    committed_bytes = open(committed, "rb").read()
    student_flags = f"--device cpu --num-envs 4 --num-minibatches 1 --max-updates {first + 2}"
    job, copy, log = run_session(tmp_path, TEACHER_MIN="0", STUDENT_MIN="5", STUDENT_RESUME="checkpoints/student.pt",
                                 STUDENT_EXTRA=student_flags, PROBE_MIN="0.05", PROBE_WORLDS="8", PROBE_STEPS="40",
                                 STUDENT_EVAL_SEEDS="1", STUDENT_RATIO_TO="results/student_train_seed?")
    assert "teacher training" not in log  # TEACHER_MIN=0: no teacher this session
    # the perception probe ran first, in one process over one recording, each PROBE_ENCODERS entry in turn
    assert log.index("perception probe: conv blind frame frame_keypoints spatial_softmax") < \
        log.index("=== probe conv") < log.index("=== probe blind") < log.index("=== probe frame:") < \
        log.index("=== probe frame_keypoints") < log.index("=== probe spatial_softmax") < \
        log.index("student distillation")
    assert log.count("8 worlds recorded") == 1 and "probes that failed" not in log
    assert "fresh net (conv)" in log and "fresh net (spatial_softmax)" in log
    assert "fresh net, blind, aux loss only" in log and "per-frame net (conv)" in log
    assert "per-frame net (spatial_softmax)" in log

    updates = logged_updates(copy / "runs/student/progress.csv")
    assert updates[-3:] == [first, first + 1, first + 2], updates[-5:]
    assert updates[0] == 1  # the committed student's log carried on, not restarted
    teacher_env = load_checkpoint(os.path.join(ROOT, "checkpoints/teacher.pt"), "cpu", ("env",))["env"]
    student = load_checkpoint(str(job / "student.pt"), "cpu", ("update", "env"))
    assert student["update"] == first + 2
    # its committed form beside it: the PPO critic kept (the committed student has one), no Adam moments
    slim = load_checkpoint(str(job / "student_slim.pt"), "cpu", ("update", "critic"))
    assert slim["update"] == first + 2 and not {"optimizer", "critic_optimizer"} & set(slim)
    # the student now throws at the newer teacher's stages, whatever it was distilled at before
    assert student["env"]["throw_stage"] == teacher_env["throw_stage"]
    assert student["env"]["objects_unlocked"] == teacher_env["objects_unlocked"]
    assert "Success:" in (copy / "results/student_train/results.md").read_text()
    assert len(json.load(open(copy / "results/student_train/results.json"))["benchmark"]["tosses"]) == 25
    # a second toss set (STUDENT_EVAL_SEEDS), pooled with the first: 12 throws each at this size
    second_set = json.load(open(copy / "results/student_train_seed1/results.json"))
    assert second_set["meta"]["seed"] == 1 and "benchmark" not in second_set
    pooled = json.load(open(copy / "results/student_train_pooled.json"))["student"]
    assert set(pooled["per_seed"]) == {"0", "1"} and pooled["episodes"] == 24
    # STUDENT_RATIO_TO: the reports its glob names (here the student's own seed 1, standing in for a teacher's) are
    # paired with the student's on the toss sets both hold
    ratio = json.load(open(copy / "results/student_train_pooled.json"))["ratio student / teacher"]
    assert ratio["sets"] == 1 and ratio["pooled"] == pytest.approx(1.0)
    assert "seed 1: **Success:" in log
    assert open(committed, "rb").read() == committed_bytes


def test_a_probe_that_fails_is_reported_and_the_others_still_run(tmp_path, monkeypatch, capsys):
    """The probe stage trains its five nets in one process (docs/student_perception_probe.py --probes): one that
    fails (an OOM at GPU scale, say) is reported with its traceback and the exit is non-zero, but the probes after it
    still train and report. On a small synthetic recording, so no scene is built."""
    import torch
    monkeypatch.syspath_prepend(os.path.join(ROOT, "docs"))
    import student_perception_probe as probe

    proprio_dim = probe.load_student(os.path.join(ROOT, "checkpoints/student.pt"), "cpu").student.obs_dims["proprio"]
    steps, worlds, gen = 32, 4, torch.Generator().manual_seed(0)
    rec = dict(depth=(3 * torch.rand(steps, worlds, 1, 64, 64, generator=gen)).half(),
               proprio=torch.randn(steps, worlds, proprio_dim, generator=gen),
               target=torch.randn(steps, worlds, 3, generator=gen), obj_pos=torch.randn(steps, worlds, 3, generator=gen),
               starts=torch.zeros(steps, worlds, dtype=torch.bool), flying=torch.ones(steps, worlds, dtype=torch.bool),
               waiting=torch.zeros(steps, worlds, dtype=torch.bool), latency=torch.full((steps, worlds), 2))
    rec["starts"][0] = True
    torch.save(rec, tmp_path / "rec.pt")

    def out_of_memory(*args, **kwargs):
        raise RuntimeError("CUDA out of memory (simulated)")
    monkeypatch.setattr(probe, "per_frame_probe", out_of_memory)
    monkeypatch.setattr("sys.argv", ["probe", "--worlds", str(worlds), "--held-out", "1", "--steps", str(steps),
                                     "--max-steps", "2", "--batch-chunks", "4", "--recording", str(tmp_path / "rec.pt"),
                                     "--device", "cpu", "--probes", "frame", "conv"])
    with pytest.raises(SystemExit, match="probes that failed: frame "):
        probe.main()
    out, err = capsys.readouterr()
    assert "CUDA out of memory (simulated)" in err
    assert out.index("=== probe frame:") < out.index("=== probe conv") < out.index("fresh net (conv), aux loss only")
