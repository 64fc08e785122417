"""docs/teacher_trend.py: which curve a teacher's training log follows, and what it says of a target.

A user reads "plateau 69.5%" off it to decide whether more of the same training can reach 87%: the fit must recover
a known plateau from a log that has one, prefer the logarithm for a log that keeps rising, and weight each update by
the episodes it finished.
"""
import csv
import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs"))
import teacher_trend  # noqa: E402


def write_log(path, success_of_update, updates=range(1, 3001), episodes=2000, seed=0):
    """A progress.csv with train_teacher.py's columns, each update's rate drawn around success_of_update(update)."""
    rng = np.random.default_rng(seed)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["update", "env_steps", "success_rate", "episode/count", "lr", "loss/kl"])
        for u in updates:
            p = success_of_update(u) / 100
            w.writerow([u, u * 262144, rng.binomial(episodes, p) / episodes, episodes, 3e-5, 0.01])
    return str(path)


def test_a_log_with_a_plateau_is_fitted_to_it_and_a_rising_one_to_the_logarithm(tmp_path, capsys):
    saturating = write_log(tmp_path / "sat.csv", lambda u: 70 - 60 * math.exp(-u / 900))
    res = teacher_trend.main([saturating, "--from-update", "200", "--out", str(tmp_path / "trend.png")])
    assert res["better_fit"] == "saturating"
    assert res["saturating"]["plateau"] == pytest.approx(70, abs=1.0) and not res["saturating"]["reaches_target"]
    assert (tmp_path / "trend.png").stat().st_size > 10_000
    rising = write_log(tmp_path / "log.csv", lambda u: -100 + 22 * math.log(u), updates=range(300, 3001))
    res = teacher_trend.main([rising, "--from-update", "200"])
    assert res["better_fit"] == "logarithm"
    # the true curve reaches 87% at exp(187 / 22)
    assert res["logarithm"]["target_at_update"] == pytest.approx(math.exp(187 / 22), rel=0.1)
    assert "87% at update" in capsys.readouterr().out


def test_bins_weight_updates_by_their_episodes_and_too_few_bins_are_refused(tmp_path):
    path = tmp_path / "weighted.csv"
    with open(path, "w", newline="") as f:  # one bin: a busy update at 80% and a quiet one at 20%
        w = csv.writer(f)
        w.writerow(["update", "env_steps", "success_rate", "episode/count", "lr", "loss/kl"])
        w.writerows([[1, 262144, 0.8, 900, 3e-5, 0.01], [2, 524288, 0.2, 100, 3e-5, 0.01],
                     [3, 786432, "", 0, 3e-5, 0.01]])
    centres, rates, episodes = teacher_trend.binned_success(str(path), bin_updates=10, from_update=0)
    assert rates.tolist() == pytest.approx([74.0]) and episodes == 1000 and centres.tolist() == [1.5]
    with pytest.raises(SystemExit, match="too few to fit"):
        teacher_trend.main([str(path), "--from-update", "0", "--bin", "10"])


def test_updates_of_a_longer_horizon_count_by_their_env_steps(tmp_path):
    """A resume at --horizon 64 logs updates of twice the env-steps: the fit counts each as two of the recipe's, so a
    log whose success follows its env-steps is fitted to that curve's plateau, and its bins sit past the logged
    update numbers."""
    rng = np.random.default_rng(1)
    path = tmp_path / "mixed.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["update", "env_steps", "success_rate", "episode/count", "lr", "loss/kl"])
        steps = 0
        for u in range(1, 2501):
            steps += 262144 * (2 if u > 1500 else 1)  # updates 1501-2500 at twice the horizon
            p = (70 - 60 * math.exp(-(steps / 262144) / 1200)) / 100
            w.writerow([u, steps, rng.binomial(4000, p) / 4000, 4000, 3e-5, 0.01])
    res = teacher_trend.main([str(path), "--from-update", "200"])
    assert res["x"] == "env_steps" and res["saturating"]["plateau"] == pytest.approx(70, abs=1.0)
    centres, _, _ = teacher_trend.binned_success(str(path), 50, 200, "env_steps")
    assert centres[-1] == pytest.approx(1500 + 2 * 975, abs=2)  # the last bin's 50 updates at twice the steps
    as_logged = teacher_trend.main([str(path), "--from-update", "200", "--x", "update"])
    assert res["saturating"]["tau_updates"] == pytest.approx(1200, rel=0.1)  # the curve's own, in recipe updates
    assert abs(as_logged["saturating"]["tau_updates"] - 1200) > 240  # counted as logged, the fit is another curve
