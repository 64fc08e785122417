"""docs/gpu_eval_sets.sh, dry-run on the CPU: several toss sets at once, everything back as one file of $OUT.

A lent machine's call brings back at most 8 files of $OUT, and $OUT is emptied for the next call: reports written
there one by one are lost (the fifty-fifth session ran 16 novel-object evaluations twice for it). The script must pack
every set's report and log into one tarball, pool each policy's sets, and name an evaluation that failed without
losing the others.
"""

import json
import os
import subprocess
import tarfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_sets_come_back_in_one_file_and_a_failed_one_is_named(tmp_path):
    out, work = tmp_path / "out", tmp_path / "work"
    # 12 worlds, 1 episode per object, no benchmark tosses: one set is 12 episodes (~30 s on 2 cores)
    env = dict(os.environ, OUT=str(out), WORK=str(work), SETS="0 1", EVAL_ENVS="12", EVAL_EPISODES="1",
               EVAL_EXTRA="--bench-tosses none --device cpu")
    done = subprocess.run(["bash", "docs/gpu_eval_sets.sh", "committed=checkpoints/teacher.pt",
                           "missing=checkpoints/no_such_teacher.pt"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 1, done.stdout + done.stderr
    # one file comes back, whatever the number of sets
    assert os.listdir(out) == ["eval_sets.tgz"]
    with tarfile.open(out / "eval_sets.tgz") as tar:
        names = {os.path.normpath(n) for n in tar.getnames()}
        reports = {s: json.load(tar.extractfile(f"./committed_seed{s}/results.json")) for s in (0, 1)}
    assert {"committed_seed0/results.md", "committed_seed1/results.md", "missing_seed0.log",
            "missing_seed1.log"} <= names, sorted(names)
    assert not any(n.endswith(".png") for n in names)
    # each set is its own throws (--seed), 12 counted episodes each
    assert all(r["episodes"] == 12 for r in reports.values()), [r["episodes"] for r in reports.values()]
    # the failures are named with the evaluation's own error, and the good policy's sets are pooled
    assert "FAILED missing_seed0" in done.stdout and "FAILED missing_seed1" in done.stdout, done.stdout
    assert "no_such_teacher.pt" in done.stdout
    assert "committed: seeds 0, 1:" in done.stdout, done.stdout


def test_a_name_that_cannot_come_back_is_refused(tmp_path):
    env = dict(os.environ, OUT=str(tmp_path / "out"), WORK=str(tmp_path / "work"))
    done = subprocess.run(["bash", "docs/gpu_eval_sets.sh", "a/b=checkpoints/teacher.pt"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "letters, digits" in done.stderr, done.stderr
    assert not (tmp_path / "work").exists()  # refused before any evaluation started
