"""Tests of the PPO teacher (models.py, train_teacher.py) on the real CatchEnv: CPU, 4 worlds, tiny networks.

Run: python -m pytest tests/test_teacher.py -q
"""
import copy
import csv
import dataclasses
import math
import os
import random
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: models.py, train_teacher.py, env.py

import train_teacher as tt  # noqa: E402
from models import (ActorCritic, ActorCriticCfg, CheckpointError, capture_rng_state, config_from_args,  # noqa: E402
                    dataclass_from_dict, load_checkpoint, load_state_checked, reset_hidden, restore_rng_state,
                    save_checkpoint)

# ======================================================================================================================
# EASY TASK. The CatchEnvCfg overrides every test here trains on. ENV AUTHOR: this is the one place to edit
# (field names and values of env.CatchEnvCfg). Unknown field names fail the `tiny_env` fixture loudly rather than
# being ignored. Now: one object size, the ball only, throws at the curriculum's easiest stage (its default start).
EASY_TASK_OVERRIDES: dict = {"object_scales": (1.0,), "objects_start": 1, "throw_stage_start": 0.0}
TINY_NUM_ENVS = 4
# ======================================================================================================================


@pytest.fixture(scope="session")
def tiny_env():
    from env import CatchEnv, CatchEnvCfg
    known = {f.name for f in dataclasses.fields(CatchEnvCfg)}
    unknown = sorted(set(EASY_TASK_OVERRIDES) - known)
    if unknown:
        pytest.fail(f"EASY_TASK_OVERRIDES in {__file__} names fields CatchEnvCfg lacks: {unknown}; "
                    f"its fields are {sorted(known)}")
    return CatchEnv(TINY_NUM_ENVS, device="cpu", cfg=CatchEnvCfg(**EASY_TASK_OVERRIDES))


SMALL_MODEL = ActorCriticCfg(rnn_hidden=32, mlp_hidden=(64, 32), critic_rnn_hidden=32, critic_mlp_hidden=(64, 32))


def small_cfg(tmp_path, **overrides) -> tt.TeacherCfg:
    """A CPU configuration small enough for a few-second test; explicit sizes, so no auto CPU switch."""
    base = dict(name="test", log_dir=str(tmp_path), device="cpu", num_envs=TINY_NUM_ENVS, horizon=8, seq_len=4,
                num_minibatches=2, epochs=2, max_minutes=None, max_updates=2, checkpoint_every=1, bench_every=0,
                model=SMALL_MODEL)
    base.update(overrides)
    return tt.TeacherCfg(**base)


def collected(cfg, env, agent, cursor=None):
    """One rollout with GAE filled in, as train() does it."""
    buf = tt.make_rollout_buffer(cfg, env, agent)
    cursor = cursor or tt.start_cursor(env, agent)
    cursor, stats = tt.collect_rollout(env, agent, buf, cursor, cfg)
    buf["advantages"], buf["returns"] = tt.compute_gae(buf["rewards"], buf["values"], buf["dones"],
                                                       buf["last_value"], cfg.gamma, cfg.lam)
    return buf, cursor, stats


# ----------------------------------------------------------------------------------------------------------------------
# Recurrent state


def test_reset_hidden_zeroes_exactly_the_finished_rows():
    h = torch.randn(2, 5, 7)
    h[:, 3] = float("nan")  # a blown-up world: must come back zero, not NaN * 0
    done = torch.tensor([True, False, False, True, False])
    out = reset_hidden({"actor": h, "critic": h[:1].clone()}, done)
    for key, ref in (("actor", h), ("critic", h[:1])):
        assert torch.equal(out[key][:, done], torch.zeros_like(ref[:, done]))
        assert torch.equal(out[key][:, ~done], ref[:, ~done])  # untouched, bit for bit


@pytest.mark.parametrize("rnn_type", ["gru", "lstm"])
def test_act_after_reset_equals_fresh_start_only_for_finished_worlds(tiny_env, rnn_type):
    torch.manual_seed(0)
    agent = ActorCritic(tiny_env.obs_dims, tiny_env.num_actions, dataclasses.replace(SMALL_MODEL, rnn_type=rnn_type))
    obs = tiny_env.reset()
    hidden = agent.initial_hidden(tiny_env.num_envs)
    for _ in range(3):  # build up a non-zero state
        action, _, _, hidden = agent.act(obs, hidden)
        obs, _, _, _ = tiny_env.step(action.clamp(-1, 1))
    assert all(h.abs().sum() > 0 for h in hidden.values())
    done = torch.tensor([True, False, True, False])

    reset = reset_hidden(hidden, done)
    mean_reset, h_reset = agent.act_deterministic(obs, reset)
    value_reset, hc_reset = agent.value(obs, reset)
    mean_fresh, h_fresh = agent.act_deterministic(obs, agent.initial_hidden(tiny_env.num_envs))
    value_fresh, hc_fresh = agent.value(obs, agent.initial_hidden(tiny_env.num_envs))
    mean_cont, h_cont = agent.act_deterministic(obs, hidden)
    value_cont, hc_cont = agent.value(obs, hidden)

    tight = dict(rtol=1e-6, atol=1e-7)
    assert torch.allclose(mean_reset[done], mean_fresh[done], **tight)
    assert torch.allclose(value_reset[done], value_fresh[done], **tight)
    assert torch.allclose(h_reset["actor"][:, done], h_fresh["actor"][:, done], **tight)
    assert torch.allclose(hc_reset["critic"][:, done], hc_fresh["critic"][:, done], **tight)
    assert torch.allclose(mean_reset[~done], mean_cont[~done], **tight)
    assert torch.allclose(value_reset[~done], value_cont[~done], **tight)
    assert torch.allclose(h_reset["actor"][:, ~done], h_cont["actor"][:, ~done], **tight)
    assert torch.allclose(hc_reset["critic"][:, ~done], hc_cont["critic"][:, ~done], **tight)
    assert not torch.allclose(mean_reset[~done], mean_fresh[~done])  # the state matters, so the test can fail


@pytest.mark.parametrize("rnn_type,segments", [("gru", False), ("lstm", False), ("gru", True), ("lstm", True)])
def test_evaluate_zeroes_state_at_episode_starts_inside_a_sequence(tiny_env, tmp_path, rnn_type, segments):
    torch.manual_seed(1)
    cfg = small_cfg(tmp_path, model=dataclasses.replace(SMALL_MODEL, rnn_type=rnn_type, rnn_segments=segments))
    agent, _ = tt.make_agent(cfg, tiny_env)
    buf, _, _ = collected(cfg, tiny_env, agent)
    T, B = buf["rewards"].shape
    obs = buf["obs"]
    h0 = {k: torch.randn_like(v[0]) for k, v in buf["hidden0"].items()}  # a non-zero state entering the sequence
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[3, 0] = starts[5, 2] = starts[6, 0] = True  # world 0 starts twice, world 2 once, worlds 1 and 3 never
    full = agent.evaluate(obs, h0, starts, buf["actions"])

    tight = dict(rtol=1e-5, atol=1e-6)
    for world, t0 in ((0, 3), (2, 5), (0, 6)):  # from a start on: as if the sequence began there from zero
        t1 = 6 if (world, t0) == (0, 3) else T
        rows = (slice(t0, t1), slice(world, world + 1))
        sub = agent.evaluate({k: v[rows] for k, v in obs.items()}, agent.initial_hidden(1), starts[rows],
                             buf["actions"][rows])
        assert torch.allclose(full.log_prob[t0:t1, world], sub.log_prob[:, 0], **tight)
        assert torch.allclose(full.value[t0:t1, world], sub.value[:, 0], **tight)
    no_starts = agent.evaluate(obs, h0, torch.zeros_like(starts), buf["actions"])
    for world in (1, 3):  # untouched rows: identical to the run without any start
        assert torch.allclose(full.log_prob[:, world], no_starts.log_prob[:, world], **tight)
        assert torch.allclose(full.value[:, world], no_starts.value[:, world], **tight)
    assert not torch.allclose(full.value[3:, 0], no_starts.value[3:, 0])  # the reset mattered

    # and on the rollout as stored (its own starts and chunk-start states), evaluate reproduces act(): ratio = 1
    C, L = T // cfg.seq_len, cfg.seq_len
    for c in range(C):
        ev = agent.evaluate({k: v[c * L:(c + 1) * L] for k, v in obs.items()},
                            {k: v[c] for k, v in buf["hidden0"].items()}, buf["episode_starts"][c * L:(c + 1) * L],
                            buf["actions"][c * L:(c + 1) * L])
        assert torch.allclose(ev.log_prob, buf["log_probs"][c * L:(c + 1) * L], **tight)
        assert torch.allclose(ev.value, buf["values"][c * L:(c + 1) * L], **tight)


@pytest.mark.parametrize("rnn_type", ["gru", "lstm"])
def test_segmented_rnn_gives_the_step_loops_values_and_gradients(rnn_type):
    """ActorCriticCfg.rnn_segments only changes how the update's RNN pass is launched, not what it computes."""
    T, B = 16, 64
    dims = {"policy": 12, "critic": 20}
    gen = torch.Generator().manual_seed(0)
    obs = {k: torch.randn(T, B, d, generator=gen) for k, d in dims.items()}
    starts = torch.rand(T, B, generator=gen) < 0.15
    starts[0, :8] = True  # rows that begin with an episode start: their stored state must be dropped
    actions = torch.randn(T, B, 5, generator=gen).clamp(-1, 1)
    results = []
    for segments in (False, True):
        torch.manual_seed(0)
        cfg = ActorCriticCfg(rnn_type=rnn_type, rnn_hidden=16, critic_rnn_hidden=16, mlp_hidden=(32,),
                             critic_mlp_hidden=(32,), rnn_segments=segments)
        agent = ActorCritic(dims, 5, cfg)
        hidden = {k: torch.randn(v.shape, generator=torch.Generator().manual_seed(1))
                  for k, v in agent.initial_hidden(B).items()}
        ev = agent.evaluate(obs, hidden, starts, actions)
        (ev.log_prob.mean() + ev.value.square().mean()).backward()
        results.append((ev, [p.grad.clone() for p in agent.parameters()]))
    (loop, loop_grads), (seg, seg_grads) = results
    assert torch.allclose(loop.log_prob, seg.log_prob, rtol=1e-5, atol=1e-5)
    assert torch.allclose(loop.value, seg.value, rtol=1e-5, atol=1e-5)
    for g_loop, g_seg in zip(loop_grads, seg_grads):
        assert torch.allclose(g_loop, g_seg, rtol=1e-4, atol=1e-6)


# ----------------------------------------------------------------------------------------------------------------------
# GAE


# Balls dropped from 15-20 cm straight onto the open palm, no latency: the easiest catch there is. The untrained
# policy's random finger targets knock most balls off; closing the fingers over the palm keeps them.
DROP_TASK_OVERRIDES: dict = dict(
    objects_start=1, object_curriculum=False, throw_curriculum=False, throw_stage_start=1.0, object_scales=(1.0,),
    target_x=(0.30, 0.32), target_y=(-0.01, 0.01), target_z=(0.40, 0.41), start_distance=(0.31, 0.33),
    start_height=(0.55, 0.6), start_azimuth_deg=0.0, speed=(0.5, 3.0), launch_angle_deg=(-90.0, 150.0),
    spin_deg_s=(0.0, 0.0), overhand_share=0.0, obs_latency_steps=(0, 0), action_latency_steps=(0, 0), episode_s=1.2,
    hold_s=0.6, refresh_every=2, noise_start_pose=0.0)


def test_a_staggered_start_keeps_held_back_worlds_fresh(tiny_env, tmp_path):
    """train() starts (and resumes) with the worlds' first throws spread over an episode (stagger_first_throws): a
    world whose throw is held back starts a new episode at every step, so its GRU state is zero when its normal wait
    begins, as after any other episode, and its waiting steps stay out of the policy loss."""
    cfg = small_cfg(tmp_path)
    assert tt.TeacherCfg().stagger_first_throws
    agent, _ = tt.make_agent(cfg, tiny_env)
    assert cfg.horizon == tiny_env.cfg.refresh_every  # so one refresh falls in the rollout
    for seed in range(200):  # a draw with a world thrown at once and one held back through the whole rollout
        tiny_env.gen.manual_seed(seed)
        cursor = tt.start_cursor(tiny_env, agent, stagger=True)
        held, thrown = tiny_env.throw_holds >= 2, ~tiny_env.waiting  # two refreshes to go: back all through
        if held.any() and thrown.any():
            break
    else:
        pytest.fail("no draw in 200 seeds held one world back and threw another at once")
    buf, _, stats = collected(cfg, tiny_env, agent, cursor)
    assert buf["episode_starts"][:, held].all(), "a held-back world's state is not kept fresh"
    assert not buf["acted"][:, held].any()
    for k, h0 in buf["hidden0"].items():  # the state stored at each sequence's start, (chunks, ..., N, H)
        assert h0[..., held, :].abs().max() == 0, k
    assert not buf["episode_starts"][1:, thrown].all(), "a thrown world's episode went on"
    assert buf["acted"][:, thrown].all()
    tiny_env.reset()  # the other tests' plain start


def test_short_training_raises_the_return_on_an_easy_task(tmp_path):
    """About 30k env steps of PPO with the default network on 64 worlds of dropped balls: the mean episode return of
    the last 8 updates clearly beats the first 8 updates' (measured: seed 1 80.2 -> 103.1, success 6.6% -> 22.5%;
    seed 2 72.0 -> 88.5; seed 0 with 32 worlds 76.1 -> 101.4). A fixed lr: the KL of so small a batch is mostly
    sampling noise, which would drive the adaptive schedule to its floor. The update's RNN pass is the step loop, with
    which these numbers were measured: the default segment pass computes the same values and gradients
    (test_segmented_rnn_gives_the_step_loops_values_and_gradients; after one whole update of this task the parameters
    agree within 3e-7), but its float rounding sends one seed's 30 updates elsewhere (seeds 1, 2, 3 with segments:
    84.3 -> 90.4, 71.1 -> 86.6, 79.0 -> 85.6; with the loop: 80.2 -> 103.1, 72.0 -> 88.5, 74.4 -> 86.6), so a
    threshold tuned on one path would test chaos."""
    from env import CatchEnv, CatchEnvCfg
    env = CatchEnv(64, device="cpu", cfg=CatchEnvCfg(seed=1, **DROP_TASK_OVERRIDES))
    cfg = tt.TeacherCfg(name="learn", log_dir=str(tmp_path), device="cpu", num_envs=64, horizon=16, num_minibatches=4,
                        max_minutes=None, max_updates=30, checkpoint_every=1000, bench_every=0, seed=1,
                        lr=5e-4, lr_schedule="fixed", model=ActorCriticCfg(rnn_segments=False),
                        stagger_first_throws=False)  # the numbers were measured with every world thrown at once
    tt.train(cfg, env=env)
    with open(tmp_path / "learn" / "progress.csv") as f:
        rows = list(csv.DictReader(f))

    def episode_mean(window, key):  # over the window's finished episodes
        done = [r for r in window if r[key] != "nan"]
        episodes = sum(float(r["episode/count"]) for r in done)
        return sum(float(r[key]) * float(r["episode/count"]) for r in done) / max(episodes, 1.0), episodes

    (first, n_first), (last, n_last) = episode_mean(rows[:8], "episode/return"), episode_mean(rows[-8:], "episode/return")
    success = [episode_mean(w, "success_rate")[0] for w in (rows[:8], rows[-8:])]
    assert n_first >= 100 and n_last >= 100, (n_first, n_last)
    assert first > 0 and last >= 1.12 * first, (f"return {first:.1f} over the first 8 updates, {last:.1f} over the last "
                                                f"8 (success {success[0]:.3f} -> {success[1]:.3f})")
    # the critic learns too, and the log says so: the explained variance of the GAE targets (measured: -1.00 at the
    # first update, a mean of 0.22 over the first 8, 0.76 over the last 8)
    explained = [float(r["value/explained_variance"]) for r in rows]
    ev_first, ev_last = sum(explained[:8]) / 8, sum(explained[-8:]) / 8
    assert ev_last > 0.5 and ev_last > ev_first + 0.2, (ev_first, ev_last)


def test_compute_gae_matches_a_plain_loop():
    g = torch.Generator().manual_seed(0)
    T, N, gamma, lam = 7, 3, 0.9, 0.8
    rewards, values, last = torch.randn(T, N, generator=g), torch.randn(T, N, generator=g), torch.randn(N, generator=g)
    dones = torch.rand(T, N, generator=g) < 0.3
    time_outs = dones & (torch.rand(T, N, generator=g) < 0.5)
    for bootstrap in (False, True):
        adv, ret = tt.compute_gae(rewards, values, dones, last, gamma, lam, time_outs if bootstrap else None)
        r, v, d = rewards.numpy().astype(np.float64), values.numpy().astype(np.float64), dones.numpy()
        if bootstrap:
            r = r + gamma * v * time_outs.numpy()
        ref = np.zeros((T, N))
        for n in range(N):
            a = 0.0
            for t in reversed(range(T)):
                next_v = last[n].item() if t == T - 1 else v[t + 1, n]
                nd = 0.0 if d[t, n] else 1.0
                a = r[t, n] + gamma * next_v * nd - v[t, n] + gamma * lam * nd * a
                ref[t, n] = a
        assert np.allclose(adv.numpy(), ref, atol=1e-5)
        assert np.allclose(ret.numpy(), ref + v, atol=1e-5)


# ----------------------------------------------------------------------------------------------------------------------
# Checkpoint and resume


def test_rng_capture_restore_round_trip():
    state = capture_rng_state()
    draws = (torch.rand(3), np.random.rand(3), random.random())
    restore_rng_state(state)
    assert torch.equal(torch.rand(3), draws[0])
    assert np.array_equal(np.random.rand(3), draws[1])
    assert random.random() == draws[2]


def test_update_from_checkpoint_equals_uninterrupted_update(tiny_env, tmp_path):
    """The update after a save/load equals the update of the run that never stopped.

    Compared on a STORED rollout: the resumed run restarts episodes (physics state is not checkpointed) and CPU
    physics need not be bit-deterministic, so the next rollout itself is not reproducible; the update is. Everything
    the update reads comes from the checkpoint: weights, Adam moments and step, KL-adapted lr, obs and value
    normalisers, the minibatch-shuffle RNG.
    """
    cfg = small_cfg(tmp_path)
    tt.seed_everything(cfg.seed)
    agent, optimizer = tt.make_agent(cfg, tiny_env)
    shuffle = torch.Generator().manual_seed(cfg.seed)
    buf, cursor, _ = collected(cfg, tiny_env, agent)
    tt.ppo_update(agent, optimizer, buf, cfg, shuffle)  # so Adam state, lr and normalisers are non-trivial
    counters = {"update": 1, "env_steps": cfg.horizon * cfg.num_envs, "wall_s": 1.0}
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, tt.make_checkpoint(cfg, agent, optimizer, tiny_env, shuffle, counters))

    rollout, _, _ = collected(cfg, tiny_env, agent, cursor)
    rollout = copy.deepcopy(rollout)  # the stored rollout both runs update from
    torch.save(rollout, tmp_path / "rollout.pt")
    tt.ppo_update(agent, optimizer, rollout, cfg, shuffle)
    uninterrupted = {k: v.clone() for k, v in agent.state_dict().items()}

    torch.manual_seed(123)  # a fresh process: different init, different RNG
    agent2, optimizer2 = tt.make_agent(cfg, tiny_env)
    shuffle2 = torch.Generator().manual_seed(999)
    got = tt.restore_checkpoint(load_checkpoint(path, "cpu", tt.CHECKPOINT_KEYS), str(path), agent2, optimizer2,
                                tiny_env, shuffle2)
    assert got["update"] == 1 and got["env_steps"] == counters["env_steps"]
    tt.ppo_update(agent2, optimizer2, torch.load(tmp_path / "rollout.pt", weights_only=True), cfg, shuffle2)
    resumed = agent2.state_dict()
    assert uninterrupted.keys() == resumed.keys()
    for k in uninterrupted:
        assert torch.allclose(uninterrupted[k], resumed[k], rtol=1e-6, atol=1e-7), k
    assert optimizer.param_groups[0]["lr"] == optimizer2.param_groups[0]["lr"]
    saved = load_checkpoint(path)["agent"]
    assert not torch.allclose(saved["action_mean.weight"], uninterrupted["action_mean.weight"])  # it did update


def test_resume_continues_counters_csv_and_budget(tiny_env, tmp_path):
    cfg = small_cfg(tmp_path, max_updates=2)
    first = tt.train(cfg, env=tiny_env)
    assert first["update"] == 2 and first["stopped_by"] == "max_updates"
    run_dir = Path(first["run_dir"])
    for name in ("checkpoint.pt", "progress.csv", "learning_curve.png", "config.json", "git.txt"):
        assert (run_dir / name).is_file(), name

    second = tt.train(dataclasses.replace(cfg, max_updates=3, resume=first["checkpoint"]), env=tiny_env)
    assert second["update"] == 3
    assert second["env_steps"] == 3 * cfg.horizon * cfg.num_envs
    assert second["wall_s"] > first["wall_s"]  # the clock continues from the saved wall time
    with open(run_dir / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(float(r["update"])) for r in rows] == [1, 2, 3]  # appended, one header
    assert float(rows[2]["wall_s"]) > float(rows[1]["wall_s"])
    for key in ("success_rate", "episode/length", "episode/return", "perf/env_steps_per_s", "perf/collect_s",
                "perf/learn_s", "loss/policy", "loss/value", "loss/entropy", "loss/kl", "lr",
                "benchmark/success_rate", "env_steps", "wall_s", "perf/solver_overflows", "perf/solver_unconverged"):
        assert key in rows[0], key
    from env import BLOWUP_CAUSES
    for name in BLOWUP_CAUSES:  # every update says why worlds blew up, if any did (counts, so whole numbers)
        assert float(rows[-1][f"perf/blowups/{name}"]).is_integer(), name
    assert all(math.isfinite(float(rows[-1][k])) for k in ("loss/policy", "loss/value", "loss/kl", "lr"))
    payload = load_checkpoint(second["checkpoint"], "cpu", tt.CHECKPOINT_KEYS)
    assert payload["update"] == 3 and payload["config"]["resume"] == first["checkpoint"]

    spent = tt.train(dataclasses.replace(cfg, max_updates=None, max_minutes=second["wall_s"] / 60.0,
                                         resume=second["checkpoint"]), env=tiny_env)
    assert spent["update"] == 3 and spent["stopped_by"] == "max_minutes"  # budget already used up: no new update


def test_warmup_rollouts_run_the_worlds_on_without_learning(tiny_env, tmp_path, monkeypatch):
    """--warmup-rollouts N after a (re)start: N rollouts are collected before the first update and none is learned
    from (one PPO update for N + 1 rollouts), their env-steps are counted, the log gets rows for updates only, and the
    first update learns from the rollout after them (the call order); a negative count is refused."""
    cfg = small_cfg(tmp_path, max_updates=1)
    first = tt.train(cfg, env=tiny_env)
    calls = []
    collect, update = tt.collect_rollout, tt.ppo_update
    monkeypatch.setattr(tt, "collect_rollout", lambda *a, **k: (calls.append("collect"), collect(*a, **k))[1])

    monkeypatch.setattr(tt, "ppo_update", lambda *a, **k: (calls.append("update"), update(*a, **k))[1])
    second = tt.train(dataclasses.replace(cfg, max_updates=2, resume=first["checkpoint"], warmup_rollouts=2),
                      env=tiny_env)
    assert calls == ["collect", "collect", "collect", "update"]
    assert second["update"] == 2 and second["env_steps"] == (1 + 2 + 1) * cfg.horizon * cfg.num_envs
    with open(Path(first["run_dir"]) / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(float(r["update"])) for r in rows] == [1, 2]
    assert int(float(rows[1]["env_steps"])) == second["env_steps"]
    with pytest.raises(ValueError, match="--warmup-rollouts"):
        tt.train(dataclasses.replace(cfg, max_updates=3, resume=second["checkpoint"], warmup_rollouts=-1),
                 env=tiny_env)


def test_resume_from_a_slimmed_checkpoint_continues_with_a_fresh_optimiser(tiny_env, tmp_path, capsys, request):
    """checkpoints/teacher.pt is committed without the optimiser and RNG states: --resume still continues the run,
    with fresh Adam moments at the lr the run had adapted to (not the initial --lr)."""
    cfg = small_cfg(tmp_path, max_updates=2)
    env_state = tiny_env.state_dict()  # the session's env: its curricula are put back afterwards
    request.addfinalizer(lambda: tiny_env.load_state_dict(env_state))
    first = tt.train(cfg, env=tiny_env)
    full = load_checkpoint(first["checkpoint"], "cpu", tt.CHECKPOINT_KEYS)
    slim_dir = tmp_path / "slim"
    slim_dir.mkdir()
    slim_path = slim_dir / "checkpoint.pt"
    slim = {k: v for k, v in full.items() if k not in ("optimizer", "rng")}
    slim["env"] = {**full["env"], "throw_stage": [0.3, 0.2]}  # a curriculum state the resume must pick up
    assert full["lr"] == full["optimizer"]["param_groups"][0]["lr"]
    slim["lr"] = 3e-5  # the KL-adapted lr the run stopped at (fixed schedule below: it must stay exactly there)
    save_checkpoint(str(slim_path), slim)
    capsys.readouterr()
    # (no staggered first throws: with them the one resumed update of 4 worlds x 8 steps can see every world still
    # waiting for its throw, no step for the actor to learn from, as when this test ran right after the one above)
    second = tt.train(dataclasses.replace(cfg, max_updates=3, resume=str(slim_path), lr_schedule="fixed",
                                          stagger_first_throws=False), env=tiny_env)
    err = capsys.readouterr().err
    assert "holds no optimizer or rng state" in err and "its saved lr 3e-05" in err
    assert second["update"] == 3 and second["env_steps"] == 3 * cfg.horizon * cfg.num_envs
    assert second["wall_s"] > first["wall_s"]
    payload = load_checkpoint(second["checkpoint"], "cpu", tt.CHECKPOINT_KEYS)  # a full checkpoint again
    assert payload["env"]["throw_stage"] == pytest.approx([0.3, 0.2])  # the curricula continued from the file
    assert payload["optimizer"]["param_groups"][0]["lr"] == payload["lr"] == 3e-5  # not cfg.lr's 5e-4
    moved = [k for k, v in payload["agent"].items() if v.is_floating_point() and not torch.equal(v, full["agent"][k])]
    assert "action_mean.weight" in moved  # it trained from the saved weights


def test_resuming_a_committed_checkpoint_writes_a_new_run_folder_and_leaves_the_file_alone(tiny_env, tmp_path, capsys,
                                                                                              request):
    """`--resume checkpoints/teacher.pt` (a file not named checkpoint.pt) trains on into a new, time-stamped run folder
    under --log-dir: the committed file and its folder stay as they were (before, the run was written into
    checkpoints/), and so does the run folder of the saved run's name."""
    env_state = tiny_env.state_dict()
    request.addfinalizer(lambda: tiny_env.load_state_dict(env_state))
    first = tt.train(small_cfg(tmp_path, max_updates=1), env=tiny_env)
    committed = tmp_path / "committed"
    committed.mkdir()
    full = load_checkpoint(first["checkpoint"], "cpu", tt.CHECKPOINT_KEYS)
    save_checkpoint(str(committed / "teacher.pt"), {k: v for k, v in full.items() if k not in ("optimizer", "rng")})
    before = (committed / "teacher.pt").read_bytes()
    capsys.readouterr()
    first_run = sorted(os.listdir(first["run_dir"]))
    second = tt.train(small_cfg(tmp_path, max_updates=2, resume=str(committed / "teacher.pt")), env=tiny_env)
    assert "the resumed run writes to" in capsys.readouterr().err
    assert os.path.basename(second["run_dir"]).startswith("teacher_") and second["update"] == 2
    assert os.path.dirname(second["run_dir"]) == str(tmp_path) and second["run_dir"] != first["run_dir"]
    assert sorted(os.listdir(committed)) == ["teacher.pt"] and (committed / "teacher.pt").read_bytes() == before
    assert sorted(os.listdir(first["run_dir"])) == first_run  # the saved run's own folder ("test") untouched
    rows = (Path(second["run_dir"]) / "progress.csv").read_text().splitlines()
    assert rows[-1].split(",")[0] == "2"  # the counters continued from the file's update 1


# ----------------------------------------------------------------------------------------------------------------------
# Checkpoint errors: one clear CheckpointError naming the path


class NotPlainData:
    pass


def assert_clear_error(excinfo, path, *words):
    msg = str(excinfo.value)
    assert str(path) in msg, msg
    for w in words:
        assert w in msg, msg
    err = excinfo.value  # raised on its own, not chained onto a torch traceback
    assert err.__cause__ is None and (err.__context__ is None or err.__suppress_context__)


def test_missing_or_corrupt_checkpoint_gives_one_clear_error(tmp_path):
    missing = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(missing)
    assert_clear_error(e, missing, "does not exist")

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(os.urandom(256))
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(garbage)
    assert_clear_error(e, garbage, "corrupt")

    good = tmp_path / "good.pt"
    save_checkpoint(good, {"a": torch.ones(1000), "b": [1, 2.0, "x", None], "c": {"d": (1, 2)}})
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:300])
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(truncated)
    assert_clear_error(e, truncated, "corrupt")

    with pytest.raises(CheckpointError) as e:
        load_checkpoint(good, required_keys=("a", "update"))
    assert_clear_error(e, good, "update")
    assert load_checkpoint(good)["b"] == [1, 2.0, "x", None]


def test_checkpoint_with_a_pickled_object_is_refused(tmp_path):
    path = tmp_path / "pickled.pt"
    torch.save({"agent": {}, "oops": NotPlainData()}, path)  # what torch.save allows and weights_only refuses
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    assert_clear_error(e, path, "weights_only")

    # and save_checkpoint never writes one: the old file stays, no temp file is left behind
    target = tmp_path / "ckpt.pt"
    save_checkpoint(target, {"v": 1})
    with pytest.raises(TypeError, match="NotPlainData"):
        save_checkpoint(target, {"v": 2, "nested": {"x": [NotPlainData()]}})
    assert load_checkpoint(target)["v"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt", "pickled.pt"]


def test_checkpoint_of_another_network_gives_shape_error(tiny_env, tmp_path):
    small = ActorCritic(tiny_env.obs_dims, tiny_env.num_actions, SMALL_MODEL)
    other = ActorCritic(tiny_env.obs_dims, tiny_env.num_actions, dataclasses.replace(SMALL_MODEL, rnn_hidden=48))
    path = tmp_path / "other.pt"
    save_checkpoint(path, {"agent": other.state_dict()})
    with pytest.raises(CheckpointError) as e:
        load_state_checked(small, load_checkpoint(path)["agent"], str(path), "agent")
    assert_clear_error(e, path, "incompatible shapes", "actor.rnn.weight_hh_l0")

    rebuilt = ActorCritic.from_description(other.describe())  # a checkpoint's "model" entry rebuilds the network
    load_state_checked(rebuilt, load_checkpoint(path)["agent"], str(path), "agent")


# ----------------------------------------------------------------------------------------------------------------------
# Command line


def test_config_from_args(capsys):
    cfg = config_from_args(tt.TeacherCfg, ["--num-envs", "64", "--bootstrap-timeouts", "--max-minutes", "none",
                                           "--model.rnn-type", "lstm", "--model.mlp-hidden", "64", "32",
                                           "--no-model.asymmetric-critic", "--lr", "3e-4",
                                           "--env.speed", "0.5", "4", "--env.obs-latency-steps", "0", "0",
                                           "--env.capture-refresh"])
    assert cfg.num_envs == 64 and cfg.bootstrap_timeouts is True and cfg.max_minutes is None and cfg.lr == 3e-4
    assert cfg.model.rnn_type == "lstm" and cfg.model.mlp_hidden == (64, 32) and cfg.model.asymmetric_critic is False
    assert cfg.env.speed == (0.5, 4.0) and cfg.env.obs_latency_steps == (0, 0) and cfg.env.capture_refresh is True
    assert config_from_args(tt.TeacherCfg, []) == tt.TeacherCfg()

    with pytest.raises(SystemExit):
        config_from_args(tt.TeacherCfg, ["--num-envz", "64"])  # unknown flags are an error, not ignored
    capsys.readouterr()
    with pytest.raises(SystemExit):
        config_from_args(tt.TeacherCfg, ["--help"])
    help_text = capsys.readouterr().out
    assert "parallel worlds" in help_text and "--no-bootstrap-timeouts" in help_text  # help from the field comments
    assert "LEAP_Hand_Sim GRU 256" in help_text  # nested ActorCriticCfg comments too

    saved = dataclasses.asdict(cfg)  # a checkpoint's config dict comes back as the same dataclass
    assert dataclass_from_dict(tt.TeacherCfg, saved) == cfg
    resumed = config_from_args(tt.TeacherCfg, ["--max-updates", "9"], defaults=cfg)  # --resume: saved cfg as default
    assert resumed.num_envs == 64 and resumed.max_updates == 9
    assert resumed.env == cfg.env  # the env settings come back with the run

