"""docs/pool_seeds.py: several toss sets of one policy pooled into one rate, as the README's status compares them."""
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs"))
import pool_seeds  # noqa: E402


def report(tmp_path, name: str, seed: int, under: tuple[int, int], over: tuple[int, int], device: str = "cuda:0",
           worlds: int = 512, split: str = "train") -> str:
    k, n = under[0] + over[0], under[1] + over[1]
    folder = tmp_path / name
    folder.mkdir()
    (folder / "results.json").write_text(json.dumps({
        "success_rate": k / n, "successes": k, "episodes": n,
        "per_mode": {"underhand": {"successes": under[0], "episodes": under[1]},
                     "overhand": {"successes": over[0], "episodes": over[1]}},
        "per_world_episode": {"first": {"successes": k, "episodes": n}},
        "meta": {"seed": seed, "checkpoint": "c.pt", "device": device, "num_envs": worlds, "episodes_per_object": 50,
                 "device_name": device, "split": split, "throw_stage": 1.0, "overhand_share": 0.5,
                 "warmup_episodes": 0}}))
    return str(folder)


def test_pooling_counts_throws_not_seeds_and_refuses_a_toss_set_twice(tmp_path, capsys):
    a = report(tmp_path, "s0", 0, (30, 60), (10, 40))  # 40 of 100
    b = report(tmp_path, "s1", 1, (150, 200), (50, 200))  # 200 of 400
    table = pool_seeds.main(["--policy", "p", a, b, "--out", str(tmp_path / "t.json")])
    row = table["p"]
    assert row["pooled"] == pytest.approx(240 / 500)  # not the mean of the two rates (0.45)
    assert row["ci95"][0] < 0.48 < row["ci95"][1]
    assert row["per_mode"]["underhand"]["rate"] == pytest.approx(180 / 260)
    assert row["per_seed"] == {"0": 0.4, "1": 0.5}
    assert json.loads((tmp_path / "t.json").read_text())["p"]["successes"] == 240
    assert "48.0%" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="given twice"):
        pool_seeds.main(["--policy", "p", a, a])
    # the CPU's seed 0 is another toss set than the GPU's: both may be pooled, and are named apart
    c = report(tmp_path, "cpu0", 0, (10, 20), (10, 20), device="cpu", worlds=64)
    both = pool_seeds.main(["--policy", "p", a, c])["p"]
    assert both["episodes"] == 140 and set(both["per_seed"]) == {"0 (cuda, 512 worlds)", "0 (cpu, 64 worlds)"}
    with pytest.raises(SystemExit, match="no evaluate.py report"):
        pool_seeds.main(["--policy", "p", str(tmp_path / "missing")])
    # a shell glob such as results/x_seed* also catches the evaluations' logs beside their folders: one clear error
    (tmp_path / "s0.log").write_text("episodes: 100%|##########| 600/600\n")
    (tmp_path / "other.json").write_text(json.dumps({"pooled": 0.5}))
    for stray in ("s0.log", "other.json"):
        with pytest.raises(SystemExit, match="is not an evaluate.py report"):
            pool_seeds.main(["--policy", "p", a, str(tmp_path / stray)])


def test_ratio_pairs_the_toss_sets_both_policies_were_scored_on(tmp_path, capsys):
    teacher = [report(tmp_path, f"t{s}", s, (25, 50), (25, 50)) for s in (0, 1, 2)]  # 50% each
    student = [report(tmp_path, "s0", 0, (20, 50), (25, 50)),  # 45%: 90%
               report(tmp_path, "s2", 2, (20, 50), (20, 50)),  # 40%: 80%
               report(tmp_path, "s10", 10, (50, 50), (50, 50))]  # a set the teacher lacks: left out
    table = pool_seeds.main(["--policy", "student", *student, "--policy", "teacher", *teacher,
                             "--ratio", "student", "teacher"])
    entry = table["ratio student / teacher"]
    assert entry["sets"] == 2
    assert entry["pooled"] == pytest.approx((85 / 200) / (100 / 200))
    assert entry["mean"] == pytest.approx(0.85)
    # two sets, sd of (0.9, 0.8) = 0.0707, t(1) = 12.706: a wide interval, as it should be with two sets
    assert entry["t95"] == pytest.approx([0.85 - 12.706 * 0.05, 0.85 + 12.706 * 0.05], abs=1e-3)
    assert list(table["student"]["per_seed"]) == ["0", "2", "10"]  # by number, not as strings
    assert "over 2 shared toss sets: pooled 85.0%" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        pool_seeds.main(["--policy", "student", *student, "--ratio", "student", "teacher"])  # no such policy
    cpu = report(tmp_path, "cpu0", 0, (10, 20), (10, 20), device="cpu", worlds=64)
    with pytest.raises(SystemExit, match="share no toss set"):
        pool_seeds.main(["--policy", "a", cpu, "--policy", "b", teacher[0], "--ratio", "a", "b"])


def test_training_and_novel_objects_are_not_pooled_or_paired(tmp_path):
    """A novel-object report with the same seed and size is another protocol, not the same throws or more of them."""
    train = report(tmp_path, "train0", 0, (25, 50), (25, 50))
    novel = report(tmp_path, "novel0", 0, (20, 50), (20, 50), split="novel")
    novel1 = report(tmp_path, "novel1", 1, (20, 50), (20, 50), split="novel")
    with pytest.raises(SystemExit, match="mixes evaluation protocols"):
        pool_seeds.main(["--policy", "p", train, novel1])
    with pytest.raises(SystemExit, match="mixes evaluation protocols"):
        pool_seeds.main(["--policy", "student", novel, "--policy", "teacher", train, "--ratio", "student", "teacher"])
    both = pool_seeds.main(["--policy", "student", novel, novel1, "--policy", "teacher", novel1,
                            "--ratio", "student", "teacher"])
    assert both["ratio student / teacher"]["sets"] == 1


def test_ratio_by_category_pools_each_category_over_the_shared_sets(tmp_path, capsys):
    """Where the student falls short: each object's (scale's, flight time's) pooled rate over the teacher's."""
    def with_objects(path: str, objects: dict) -> str:
        file = os.path.join(path, "results.json")
        data = json.loads(open(file).read())
        data["per_object"] = {k: {"successes": s, "episodes": n} for k, (s, n) in objects.items()}
        open(file, "w").write(json.dumps(data))
        return path
    teacher = [with_objects(report(tmp_path, f"t{s}", s, (25, 50), (25, 50)), {"rod": (20, 50), "ball": (30, 50)})
               for s in (0, 1)]
    student = [with_objects(report(tmp_path, "s0", 0, (20, 50), (20, 50)), {"rod": (10, 50), "ball": (30, 50)}),
               with_objects(report(tmp_path, "s1", 1, (20, 50), (24, 50)), {"rod": (14, 50), "ball": (30, 50)}),
               with_objects(report(tmp_path, "s9", 9, (0, 50), (0, 50)), {"rod": (0, 50), "ball": (0, 50)})]
    table = pool_seeds.main(["--policy", "student", *student, "--policy", "teacher", *teacher,
                             "--ratio", "student", "teacher"])
    by_object = table["ratio student / teacher"]["per_object"]
    assert by_object["rod"] == pytest.approx((24 / 100) / (40 / 100))  # seed 9, which the teacher lacks, left out
    assert by_object["ball"] == pytest.approx(1.0)
    assert table["student"]["per_object"]["rod"]["episodes"] == 150  # the policy's own pool keeps all its sets
    assert "by object, lowest first: rod 60%, ball 100%" in capsys.readouterr().out


def test_plot_draws_the_ratio_pairs_and_needs_one(tmp_path, capsys):
    """--plot: the ratio by object, scale and flight time as a PNG; without a --ratio there is nothing to draw."""
    teacher = [report(tmp_path, f"t{s}", s, (25, 50), (25, 50)) for s in (0, 1)]
    student = [report(tmp_path, f"s{s}", s, (20, 50), (22, 50)) for s in (0, 1)]
    png = tmp_path / "ratio.png"
    pool_seeds.main(["--policy", "student", *student, "--policy", "teacher", *teacher, "--ratio", "student", "teacher",
                     "--plot", str(png)])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"wrote {png}" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        pool_seeds.main(["--policy", "student", *student, "--plot", str(tmp_path / "none.png")])
    assert "--plot draws the --ratio pairs" in capsys.readouterr().err and not (tmp_path / "none.png").exists()


def test_the_pooled_checkpoints_name_the_update_each_report_was_scored_at(tmp_path):
    """Two evaluations of checkpoints/teacher.pt made at different updates are two policies: the pooled row lists
    both, so a pool that mixed them shows it."""
    a, b = report(tmp_path, "s0", 0, (30, 60), (10, 40)), report(tmp_path, "s1", 1, (30, 60), (10, 40))
    for folder, update in ((a, 2112), (b, 2238)):
        path = os.path.join(folder, "results.json")
        data = json.loads(open(path).read())
        data["meta"]["checkpoint_update"] = update
        open(path, "w").write(json.dumps(data))
    row = pool_seeds.main(["--policy", "p", a, b])["p"]
    assert row["checkpoints"] == ["c.pt (update 2112)", "c.pt (update 2238)"]
    old = report(tmp_path, "s2", 2, (30, 60), (10, 40))  # a report from before the key: the path alone
    assert pool_seeds.main(["--policy", "p", old])["p"]["checkpoints"] == ["c.pt"]


def test_teacher_arms_weigh_each_update_by_the_episodes_it_finished(tmp_path, capsys):
    """docs/plot_teacher_arms.py: an update that finished 10 episodes, none caught, beside one that finished 990, all
    caught, is a 99% bin, not the 50% a mean of per-update rates gives; a log without the columns is refused."""
    import plot_teacher_arms
    log = tmp_path / "progress.csv"
    rows = ["update,success_rate,episode/count,lr,loss/kl", "5,0.9,100,1e-4,0.02",  # before --from-update: left out
            "6,0.0,10,1e-4,0.02", "7,1.0,990,1e-4,0.02", "8,0.5,1000,1e-4,0.02"]
    log.write_text("\n".join(rows) + "\n")
    read = plot_teacher_arms.read_log(str(log), from_update=5)
    mids, rates = plot_teacher_arms.binned_success(read, width=2)
    assert mids == [6.5, 8.0] and rates == pytest.approx([0.99, 0.5])
    assert plot_teacher_arms.read_log(str(log), from_update=5, to_update=7)["update"] == [6.0, 7.0]  # (a later resume)
    out = tmp_path / "arms.png"
    plot_teacher_arms.main(["--from-update", "5", "--bin", "2", "--last", "3", "--skip", "0", "--out", str(out),
                            f"one arm={log}"])
    printed = capsys.readouterr().out
    assert "last 3: 74.50% of 2000 episodes" in printed and out.stat().st_size > 0
    with pytest.raises(SystemExit, match="no loss/bounds column"):  # a --panel the log does not hold
        plot_teacher_arms.main(["--from-update", "5", "--panel", "loss/bounds", "--out", str(out), f"one arm={log}"])
    bad = tmp_path / "student.csv"
    bad.write_text("update,success_rate,loss/imitation\n1,0.5,1.0\n")
    with pytest.raises(SystemExit, match="not a train_teacher.py log"):
        plot_teacher_arms.read_log(str(bad), from_update=0)


def test_teacher_arms_of_different_update_sizes_meet_on_env_steps(tmp_path, capsys):
    """--x env_steps: an arm at --horizon 64 (twice the env-steps an update) beside the recipe's is drawn and its slope
    measured against env-steps, so two arms that learn alike per env-step show the same slope."""
    import plot_teacher_arms
    logs = {}
    for name, per_update in (("h32", 262144), ("h64", 524288)):
        rows = ["update,env_steps,success_rate,episode/count,lr,loss/kl"]
        for i in range(1, 65):  # success rises 1 point per 10 M env-steps in both
            steps = 100_000_000 + i * per_update
            rows.append(f"{100 + i},{steps},{0.5 + (steps - 100_000_000) / 1e9:.6f},1000,3e-5,0.01")
        logs[name] = tmp_path / f"{name}.csv"
        logs[name].write_text("\n".join(rows) + "\n")
    plot_teacher_arms.main(["--from-update", "100", "--x", "env_steps", "--bin", "8", "--skip", "0", "--out",
                            str(tmp_path / "x.png")] + [f"{n}={p}" for n, p in logs.items()])
    printed = capsys.readouterr().out.splitlines()
    slopes = [float(line.split("slope ")[1].split()[0]) for line in printed if "slope" in line]
    assert slopes == pytest.approx([10.0, 10.0], abs=1e-3) and all("M env-steps" in ln for ln in printed[:2])
    plot_teacher_arms.main(["--from-update", "100", "--bin", "8", "--skip", "0", "--out", str(tmp_path / "u.png")]
                           + [f"{n}={p}" for n, p in logs.items()])
    per_update = [float(line.split("slope ")[1].split()[0]) for line in capsys.readouterr().out.splitlines()
                  if "slope" in line]
    assert per_update[1] == pytest.approx(2 * per_update[0], rel=1e-3)  # per logged update the h64 arm looks faster


def test_ratio_pairs_throw_by_throw_where_both_reports_list_their_throws(tmp_path, capsys):
    """evaluate.py --paired-tosses reports list each throw's outcome by its launch index: the ratio then also gives
    the difference of the rates with the paired interval, from the throws one policy alone caught, which is
    narrower than two unpaired sets' when the same throws are hard for both; reports without the list get none."""
    def with_throws(folder: str, success: list[bool]) -> str:
        path = os.path.join(folder, "results.json")
        rep = json.load(open(path))
        rep["throws"] = {"index": list(range(len(success))), "success": success}
        rep["successes"], rep["episodes"] = sum(success), len(success)
        rep["success_rate"] = sum(success) / len(success)
        json.dump(rep, open(path, "w"))
        return folder
    # 100 throws: both catch the first 50, the new one also 10 more (50-59), the old one 4 more (60-63)
    new = [i < 60 for i in range(100)]
    old = [i < 50 or 60 <= i < 64 for i in range(100)]
    a = with_throws(report(tmp_path, "new0", 0, (30, 50), (30, 50)), new)
    b = with_throws(report(tmp_path, "old0", 0, (27, 50), (27, 50)), old)
    entry = pool_seeds.main(["--policy", "new", a, "--policy", "old", b, "--ratio", "new", "old"])["ratio new / old"]
    paired = entry["paired"]
    assert (paired["throws"], paired["both"], paired["num_only"], paired["den_only"]) == (100, 50, 10, 4)
    assert paired["difference"] == pytest.approx(0.06)
    width = paired["ci95"][1] - paired["ci95"][0]
    assert width == pytest.approx(2 * 1.96 * (14 - 100 * 0.06 ** 2) ** 0.5 / 100)
    assert width < 0.6 * (paired["unpaired_ci95"][1] - paired["unpaired_ci95"][0])
    assert "paired by throw over 100 throws: +6.0 points" in capsys.readouterr().out
    plain = [report(tmp_path, f"p{s}", 0, (30, 50), (30, 50)) for s in ("a", "b")]
    entry = pool_seeds.main(["--policy", "x", plain[0], "--policy", "y", plain[1], "--ratio", "x", "y"])["ratio x / y"]
    assert "paired" not in entry
