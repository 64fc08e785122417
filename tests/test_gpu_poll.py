"""docs/gpu_poll.sh, the short poll a GPU session repeats while its runs go on in the background.

A poll that is taken back with its machine returns nothing, so each must be short and bring back what a lost machine
would take with it: the run's latest checkpoint (only when it changed: replies are limited), its log and the
reports the session wrote. Run here on fake run folders, no GPU.
"""

import os
import subprocess
import tarfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def fake_run(tmp_path, stage: str):
    """A JOB folder at `stage` and its private copy with a teacher run folder, a tracked report, one rewritten in
    place and a new one."""
    job, copy = tmp_path / "jobA", tmp_path / "repoA"
    (copy / "runs/teacher").mkdir(parents=True)
    job.mkdir()
    (job / "STAGE").write_text(stage + "\n")
    (job / "log.txt").write_text("=== 18:27:49 teacher training: 8192 worlds\n")
    old = time.time() - 3600
    (job / ".started").touch()  # gpu_session.sh's mark, before it copies the tree
    os.utime(job / ".started", (old + 60, old + 60))
    (job / "results.tar.gz").write_bytes(b"the whole tracked results/ too")  # too big for a reply: stays
    (copy / "results/teacher_train_old").mkdir(parents=True)  # a tracked report, as old as the tree
    (copy / "results/teacher_train_old/results.md").write_text("old\n")
    (copy / "results/teacher_train").mkdir()  # a tracked report this session rewrote in place: its folder stays old
    (copy / "results/teacher_train/results.md").write_text("**Success: 60.7%**\n")
    for f in ("results/teacher_train_old/results.md", "results/teacher_train_old", "results/teacher_train"):
        os.utime(copy / f, (old, old))
    (copy / "results/teacher_train_seed3").mkdir()  # one this session wrote
    (copy / "results/teacher_train_seed3/results.md").write_text("**Success: 60.0%**\n")
    (copy / "runs/teacher/progress.csv").write_text("update,success_rate\n2359,0.6\n2360,0.61\n")
    (copy / "runs/teacher/checkpoint.pt").write_bytes(b"weights of update 2360")
    return job, copy


def poll(tmp_path, jobs: str, poll_s: str, out_name: str):
    out = tmp_path / out_name
    env = dict(os.environ, OUT=str(out), JOBS=jobs, POLL_S=poll_s, POLL_STATE=str(tmp_path / "state"))
    t0 = time.monotonic()
    done = subprocess.run(["bash", "docs/gpu_poll.sh"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    return done, out, time.monotonic() - t0


def test_poll_brings_back_a_changed_checkpoint_once_and_the_new_reports(tmp_path):
    job, copy = fake_run(tmp_path, "done")
    done, out, seconds = poll(tmp_path, f"{job}:{copy}", "30", "out1")
    assert done.returncode == 0, done.stderr
    assert seconds < 20, "every run is done: the poll must not wait out POLL_S"
    assert "all done" in done.stdout and "last update: 2360" in done.stdout
    assert (out / "jobA_teacher.pt").read_bytes() == b"weights of update 2360"
    with tarfile.open(out / "jobA.tgz") as tar:
        names = set(tar.getnames())
    assert {"./log.txt", "./STAGE", "./runs/teacher/progress.csv", "./results/teacher_train_seed3/results.md",
            "./results/teacher_train/results.md"} <= names
    assert not any("teacher_train_old" in n for n in names), "a tracked report the session did not write came back"
    assert "./results.tar.gz" not in names, "the JOB's results.tar.gz holds all of results/: past a reply's 16 MiB"

    # unchanged since the last poll: not sent again (replies are limited); rewritten: sent
    done, out, _ = poll(tmp_path, f"{job}:{copy}", "30", "out2")
    assert done.returncode == 0 and not (out / "jobA_teacher.pt").exists() and (out / "jobA.tgz").exists()
    ckpt = copy / "runs/teacher/checkpoint.pt"
    ckpt.write_bytes(b"weights of update 2380")
    later = time.time() + 5
    os.utime(ckpt, (later, later))
    done, out, _ = poll(tmp_path, f"{job}:{copy}", "30", "out3")
    assert (out / "jobA_teacher.pt").read_bytes() == b"weights of update 2380"


def test_poll_waits_for_a_running_job_and_refuses_a_malformed_one(tmp_path):
    job, copy = fake_run(tmp_path, "teacher training: 8192 worlds")
    done, out, seconds = poll(tmp_path, f"{job}:{copy}", "6", "out")
    assert done.returncode == 0, done.stderr
    assert seconds >= 6 and "all done" not in done.stdout
    assert "stage: teacher training" in done.stdout and (out / "jobA_teacher.pt").exists()
    done, _, seconds = poll(tmp_path, str(job), "30", "bad")
    assert done.returncode == 2 and "is not JOB:COPY_TO" in done.stderr and seconds < 20
