"""docs/gpu_arms.sh, the call that starts a GPU session's teacher arms, run on the CPU from a copy of the repository.

That call comes after seven calls of carried pieces: a check that fails there costs them all (the fifty-fifth
session's first try stopped at the SHA check, its .gpu/SHA256 left out of the carry). So: a wrong piece set or a
missing run folder is refused before anything starts, the arms' flags are split as written and the run folder goes
with the tree, and one real arm resumes the committed teacher and is polled back.
"""

import hashlib
import os
import shutil
import signal
import subprocess
import tarfile
import time

import pytest

from models import load_checkpoint

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def fake_package(root, tree) -> None:
    """A package of one module (fake_module.py) in two pieces under root/pieces and its SHA256 in tree/.gpu/, as the
    pieces' calls and .gpu/SHA256 leave them on a lent machine."""
    (root / "pkg").mkdir()
    (root / "pkg" / "fake_module.py").write_text("FAKE = 1\n")
    package = root / "package.tar.xz"
    with tarfile.open(package, "w:xz") as tar:
        tar.add(root / "pkg" / "fake_module.py", arcname="fake_module.py")
    pieces = root / "pieces"
    pieces.mkdir()
    data = package.read_bytes()
    (pieces / "piece.0").write_bytes(data[: len(data) // 2])
    (pieces / "piece.1").write_bytes(data[len(data) // 2:])
    (tree / ".gpu").mkdir()
    (tree / ".gpu" / "SHA256").write_text(hashlib.sha256(data).hexdigest() + "\n")


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    """A copy of the working tree (tracked and untracked-not-ignored files, as a lent machine gets it) with a fake
    package in two pieces and its SHA256 under .gpu/ (no kernel cache: that branch only prints)."""
    root = tmp_path_factory.mktemp("gpu_arms")
    copy = root / "repo"
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, check=True).stdout.split(b"\0")
    for f in filter(None, files):
        src = os.path.join(ROOT, f.decode())
        if os.path.isfile(src):
            dst = copy / f.decode()
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    fake_package(root, copy)
    return root


def arms(repo, tmp_path, **settings):
    env = {k: v for k, v in os.environ.items() if k != "OUT"}  # no poll unless a test asks for one
    env.update({"SITE": str(tmp_path / "site"), "PIECES": str(repo / "pieces"), "JOB_ROOT": str(tmp_path / "jobs"),
                **settings})
    return subprocess.run(["bash", "docs/gpu_arms.sh"], cwd=repo / "repo", env=env, capture_output=True, text=True,
                          timeout=900)


def test_wrong_pieces_or_a_missing_run_folder_are_refused_before_anything_starts(repo, tmp_path):
    wrong = tmp_path / "wrong"
    wrong.mkdir()
    (wrong / "piece.0").write_bytes((repo / "pieces" / "piece.0").read_bytes())  # piece.1 not carried yet
    done = arms(repo, tmp_path, PIECES=str(wrong))
    assert done.returncode == 2 and "SHA256 differs" in done.stderr and "piece.0" in done.stderr, done.stderr
    done = arms(repo, tmp_path, TEACHER_RESUME="runs/no_such_run")
    assert done.returncode == 2 and "runs/no_such_run/checkpoint.pt" in done.stderr, done.stderr
    done = arms(repo, tmp_path, ARMS="--entropy-coef 0.005")
    assert done.returncode == 2 and "NAME:" in done.stderr, done.stderr
    assert not (tmp_path / "site").exists() and not (tmp_path / "jobs").exists()


@pytest.mark.skipif(shutil.which("xz") is None, reason="the pieces are unpacked with xz")
def test_arms_split_as_written_and_the_run_folder_travels_with_the_tree(repo, tmp_path):
    run = repo / "repo" / "runs" / "teacher_prev"
    run.mkdir(parents=True)
    shutil.copy2(repo / "repo" / "checkpoints" / "teacher.pt", run / "checkpoint.pt")
    (run / "progress.csv").write_text("update\n1\n")
    done = arms(repo, tmp_path, DRY_RUN="1", TEACHER_RESUME="runs/teacher_prev",
                ARMS="A: B:--entropy-coef 0.005 --horizon 64 C:--desired-kl 0.004")
    assert done.returncode == 0, done.stdout + done.stderr
    assert (tmp_path / "site" / "fake_module.py").read_text() == "FAKE = 1\n"  # the pieces, joined and unpacked
    lines = {line.split()[1]: line for line in done.stdout.splitlines() if line.startswith("arm ")}
    assert set(lines) == {"A", "B", "C"}
    assert "TEACHER_EXTRA=''" in lines["A"] or "TEACHER_EXTRA= " in lines["A"], lines["A"]
    assert r"TEACHER_EXTRA=--entropy-coef\ 0.005\ --horizon\ 64 " in lines["B"], lines["B"]
    assert r"TEACHER_EXTRA=--desired-kl\ 0.004 " in lines["C"] and f"JOB={tmp_path}/jobs/jobC" in lines["C"]
    assert r"EVAL_EXTRA=--paired-tosses" in lines["A"] and r"TEACHER_EVAL_SEEDS=1\ 2\ 3\ 4\ 5\ 6\ 7" in lines["A"]
    # the run folder went with the copied tree (gpu_session.sh resumes it from there); .gpu/ did not
    copied = tmp_path / "jobs" / "repoP"
    assert (copied / "runs" / "teacher_prev" / "checkpoint.pt").is_file() and not (copied / ".gpu").exists()
    assert "no kernel cache carried" in done.stdout
    # a second call finds the package unpacked and does not need the pieces again; a kernel cache copied beside the
    # pieces in an earlier call is unpacked into the cache folder
    beside = tmp_path / "beside"
    beside.mkdir()
    (tmp_path / "cached").mkdir()
    (tmp_path / "cached" / "warp").mkdir()
    (tmp_path / "cached" / "warp" / "kernel.cubin").write_bytes(b"cubin")
    with tarfile.open(beside / "warp_cache.part.00", "w:xz") as tar:
        tar.add(tmp_path / "cached" / "warp", arcname="warp")
    again = arms(repo, tmp_path, DRY_RUN="1", PIECES=str(beside), HOME=str(tmp_path / "home"))
    assert again.returncode == 0 and "already unpacked" in again.stdout, again.stdout + again.stderr
    assert (tmp_path / "home" / ".cache" / "warp" / "kernel.cubin").read_bytes() == b"cubin"


@pytest.mark.skipif(shutil.which("xz") is None, reason="the pieces are unpacked with xz")
def test_a_run_folder_staged_beside_the_pieces_is_resumed_from_there(repo, tmp_path):
    """Since the tracked tree passed 48 MiB, the tree, a 15-MB checkpoint and its log no longer fit one call: an earlier
    call stages the run folder beside the pieces, and the starting call takes it from there into the arms' tree."""
    pieces = tmp_path / "pieces"
    shutil.copytree(repo / "pieces", pieces)
    staged = pieces / "runs" / "teacher_staged"
    staged.mkdir(parents=True)
    shutil.copy2(repo / "repo" / "checkpoints" / "teacher.pt", staged / "checkpoint.pt")
    (staged / "progress.csv").write_text("update\n1\n")
    assert not (repo / "repo" / "runs" / "teacher_staged").exists()
    done = arms(repo, tmp_path, DRY_RUN="1", PIECES=str(pieces), TEACHER_RESUME="runs/teacher_staged")
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"run folder runs/teacher_staged from {pieces}" in done.stdout
    copied = tmp_path / "jobs" / "repoP" / "runs" / "teacher_staged"
    assert (copied / "checkpoint.pt").read_bytes() == (staged / "checkpoint.pt").read_bytes()
    assert (copied / "progress.csv").read_text() == "update\n1\n"
    shutil.rmtree(staged)  # neither in the tree nor staged: refused, naming both places
    done = arms(repo, tmp_path, DRY_RUN="1", PIECES=str(pieces), TEACHER_RESUME="runs/teacher_staged")
    assert done.returncode == 2 and f"or in {pieces}" in done.stderr, done.stderr


@pytest.mark.skipif(shutil.which("xz") is None, reason="the pieces and the results are packed with xz")
def test_one_arm_resumes_the_committed_teacher_and_is_polled_back(repo, tmp_path):
    committed = repo / "repo" / "checkpoints" / "teacher.pt"
    first = load_checkpoint(str(committed), "cpu", ("update",))["update"]
    out = tmp_path / "out"
    done = arms(repo, tmp_path, OUT=str(out), POLL_S="600", TEACHER_RESUME="checkpoints/teacher.pt", TEACHER_MIN="8",
                ARMS=f"A:--device cpu --num-envs 4 --num-minibatches 2 --max-updates {first + 1}", TEACHER_EVAL_SEEDS="",
                EVAL_ENVS="12", EVAL_EPISODES="1", EVAL_EXTRA="--bench-tosses none")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "all done" in done.stdout, done.stdout[-3000:]
    job = tmp_path / "jobs" / "jobA"
    log = (job / "log.txt").read_text()
    assert "--max-updates" in log and (job / "STAGE").read_text().strip() == "done", log[-2000:]
    progress = (tmp_path / "jobs" / "repoA" / "runs" / "teacher" / "progress.csv").read_text().splitlines()
    assert progress[-1].split(",")[0] == str(first + 1), progress[-1][:80]
    assert (out / "jobA.tgz").is_file()  # the poll brought the arm's log and progress back


@pytest.mark.skipif(shutil.which("xz") is None or shutil.which("setsid") is None, reason="xz and setsid")
def test_the_starting_call_returns_through_a_pipe_while_its_arms_run_on(tmp_path):
    """A caller reading the call's output through a pipe (`bash docs/gpu_arms.sh | tail`) gets it back when the
    call ends, not when the arms do: the fifty-sixth session's starting call waited on its arms into its 300-s limit,
    its printed output lost. Here each arm is a stand-in that records its pid and sleeps for a minute."""
    repo = tmp_path / "repo"
    (repo / "docs").mkdir(parents=True)
    shutil.copy2(os.path.join(ROOT, "docs", "gpu_arms.sh"), repo / "docs")
    (repo / "docs" / "gpu_session.sh").write_text('echo $$ > "$JOB.pid"; echo arm started; sleep 60\n')
    (repo / "docs" / "gpu_poll.sh").write_text("echo polled\n")
    fake_package(tmp_path, repo)
    jobs = tmp_path / "jobs"
    env = {**os.environ, "SITE": str(tmp_path / "site"), "PIECES": str(tmp_path / "pieces"), "JOB_ROOT": str(jobs),
           "OUT": str(tmp_path / "out"), "ARMS": "A: B:--horizon 64", "ARM_GAP_S": "1"}
    start = time.monotonic()
    try:
        done = subprocess.run(["bash", "-c", "bash docs/gpu_arms.sh 2>&1 | tail -n 20"], cwd=repo, env=env,
                              capture_output=True, text=True, timeout=55)
        elapsed = time.monotonic() - start
        assert done.returncode == 0 and "arm B started" in done.stdout and "polled" in done.stdout, done.stdout
        assert elapsed < 40, f"the call took {elapsed:.0f} s: it waited for its arms"
        for arm in "AB":  # each arm still running after the call, its output in its own file
            pid = int((jobs / f"job{arm}.pid").read_text())
            os.kill(pid, 0)
            assert "arm started" in (jobs / f"job{arm}.out").read_text()
    finally:
        for arm in "AB":
            pid_file = jobs / f"job{arm}.pid"
            if pid_file.exists():
                try:
                    os.killpg(int(pid_file.read_text()), signal.SIGTERM)  # setsid: the arm leads its own group
                except ProcessLookupError:
                    pass
