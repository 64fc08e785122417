"""torchrun-style data-parallel training on the CPU (gloo): 2 processes spawned with torch.multiprocessing, each with
the WORLD_SIZE/RANK variables torchrun sets, so models.init_distributed() takes the same path as under torchrun.

  1. the PPO update on a synthetic rollout per rank (no simulator): identical networks, lr and normalisers on both
     ranks after the update, though the ranks' data differ; the normaliser equals one fed both ranks' batches
  2. train_teacher.train, 2 ranks x 2 worlds of the real CatchEnv, 1 update: same parameters on both ranks, different
     rollouts, and rank 0 alone writes the checkpoint and the log

Run: python -m pytest tests/test_distributed.py -q
"""
import dataclasses
import os
import socket
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import torch.multiprocessing as mp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import train_teacher as tt  # noqa: E402
from models import ActorCriticCfg, RunningMeanStd, broadcast_module_, init_distributed  # noqa: E402

SMALL_MODEL = ActorCriticCfg(rnn_hidden=32, mlp_hidden=(64, 32), critic_rnn_hidden=32, critic_mlp_hidden=(64, 32))
WORLD = 2


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def as_torchrun(rank: int, port: int) -> None:
    """The environment torchrun gives rank `rank` of WORLD processes on one host."""
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(WORLD), RANK=str(rank),
                      LOCAL_RANK=str(rank), LOCAL_WORLD_SIZE=str(WORLD), OMP_NUM_THREADS="1")
    torch.set_num_threads(1)


def flat_state(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([t.detach().reshape(-1).double() for t in list(module.parameters()) + list(module.buffers())])


# ----------------------------------------------------------------------------------------------------------------------
# 1. PPO update on a synthetic rollout


def synthetic_rollout(cfg, env, agent, gen: torch.Generator) -> dict:
    """Random observations/actions/rewards; log-probs and values from the agent, so the PPO ratio starts at 1."""
    buf = tt.make_rollout_buffer(cfg, env, agent)
    T, L = cfg.horizon, cfg.seq_len
    for k, o in buf["obs"].items():
        o.copy_(torch.randn(o.shape, generator=gen) * 2 + 1)
    buf["actions"].copy_(torch.randn(buf["actions"].shape, generator=gen))
    buf["rewards"].copy_(torch.rand(buf["rewards"].shape, generator=gen))
    buf["dones"].copy_(torch.rand(buf["dones"].shape, generator=gen) < 0.1)
    buf["episode_starts"][1:] = buf["dones"][:-1]
    with torch.no_grad():
        for c in range(T // L):
            rows = slice(c * L, (c + 1) * L)
            ev = agent.evaluate({k: v[rows] for k, v in buf["obs"].items()}, {k: v[c] for k, v in buf["hidden0"].items()},
                                buf["episode_starts"][rows], buf["actions"][rows])
            buf["log_probs"][rows], buf["values"][rows] = ev.log_prob, ev.value
    buf["advantages"], buf["returns"] = tt.compute_gae(buf["rewards"], buf["values"], buf["dones"], buf["last_value"],
                                                       cfg.gamma, cfg.lam)
    return buf


def update_worker(rank: int, port: int, out_dir: str) -> None:
    as_torchrun(rank, port)
    r, world, _, device = init_distributed()
    assert (r, world, device) == (rank, WORLD, "cpu")
    cfg = tt.TeacherCfg(device="cpu", num_envs=6, horizon=8, seq_len=4, num_minibatches=3, epochs=2, model=SMALL_MODEL,
                        desired_kl=1e-9)  # tiny target: the adaptive lr moves every epoch
    env = SimpleNamespace(obs_dims={"policy": 5, "critic": 7}, num_actions=3, num_envs=cfg.num_envs)
    torch.manual_seed(100 + rank)  # each rank draws its own initial weights ...
    agent, optimizer = tt.make_agent(cfg, env)
    before = flat_state(agent).clone()
    broadcast_module_(agent)  # ... and train() replaces them with rank 0's
    buf = synthetic_rollout(cfg, env, agent, torch.Generator().manual_seed(rank))  # different data per rank
    stats = tt.ppo_update(agent, optimizer, buf, cfg, torch.Generator().manual_seed(0))
    torch.save({"before": before, "after": flat_state(agent), "lr": optimizer.param_groups[0]["lr"],
                "obs": {k: v.clone() for k, v in buf["obs"].items()}, "rewards": buf["rewards"].clone(),
                "normalizers": {k: (m.count.clone(), m.mean.clone(), m.var.clone())
                                for k, m in agent.obs_normalizers.items()},
                "kl": float(stats["loss/kl"])}, os.path.join(out_dir, f"rank{rank}.pt"))
    torch.distributed.destroy_process_group()


def test_ppo_update_keeps_ranks_identical_on_different_data(tmp_path):
    mp.spawn(update_worker, args=(free_port(), str(tmp_path)), nprocs=WORLD, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt") for r in range(WORLD))
    assert not torch.equal(r0["before"], r1["before"])  # the seeds differed, so the broadcast mattered
    assert not torch.equal(r0["rewards"], r1["rewards"])  # the ranks trained on different data
    assert not torch.equal(r0["after"], r0["before"])  # the update moved the weights
    assert torch.equal(r0["after"], r1["after"])  # averaged gradients + common lr: the same network, bit for bit
    assert r0["lr"] == r1["lr"] != tt.TeacherCfg().lr  # the KL-adapted lr moved, the same on both ranks
    # the normalisers merged both ranks' batches: equal to one normaliser fed the two batches
    for k, (count, mean, var) in r0["normalizers"].items():
        ref = RunningMeanStd(mean.shape[0])
        ref.update(torch.cat([r0["obs"][k], r1["obs"][k]], 1))
        assert count == ref.count == 2 * r0["obs"][k][..., 0].numel()
        assert torch.allclose(mean, ref.mean) and torch.allclose(var, ref.var)
        assert torch.equal(mean, r1["normalizers"][k][1]) and torch.equal(var, r1["normalizers"][k][2])


# ----------------------------------------------------------------------------------------------------------------------
# 2. train_teacher.train on the real CatchEnv, 2 ranks x 2 worlds, 1 update


def train_worker(rank: int, port: int, log_dir: str) -> None:
    as_torchrun(rank, port)
    from env import CatchEnv, CatchEnvCfg
    from test_teacher import EASY_TASK_OVERRIDES
    rollouts = []
    collect = tt.collect_rollout

    def recording_collect(env, agent, buf, cursor, cfg, viewer=None):  # keep this rank's rollout for the check
        out = collect(env, agent, buf, cursor, cfg, viewer)
        rollouts.append({"rewards": buf["rewards"].clone(), "actions": buf["actions"].clone()})
        return out

    tt.collect_rollout = recording_collect
    agents = []
    make_agent = tt.make_agent
    tt.make_agent = lambda cfg, env: agents.append(make_agent(cfg, env)) or agents[-1]  # keep the trained agent
    cfg = tt.TeacherCfg(name="ddp", log_dir=log_dir, device="cpu", num_envs=2, horizon=8, seq_len=4, num_minibatches=2,
                        epochs=2, max_minutes=None, max_updates=1, checkpoint_every=1, bench_every=0, model=SMALL_MODEL)
    init_distributed()
    # the env train() would build for this rank (make_env: seed + rank), on the easy task of test_teacher.py
    env = CatchEnv(cfg.num_envs, device="cpu", cfg=CatchEnvCfg(**EASY_TASK_OVERRIDES, seed=cfg.seed + rank))
    summary = tt.train(cfg, env=env)
    torch.save({"params": flat_state(agents[0][0]), "rollouts": rollouts, "summary": {k: v for k, v in summary.items() if k != "last"},
                "last": summary["last"]}, os.path.join(log_dir, f"rank{rank}.pt"))
    torch.distributed.destroy_process_group()


def test_train_two_ranks_on_catch_env(tmp_path):
    mp.spawn(train_worker, args=(free_port(), str(tmp_path)), nprocs=WORLD, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt") for r in range(WORLD))
    assert len(r0["rollouts"]) == len(r1["rollouts"]) == 1
    assert not torch.equal(r0["rollouts"][0]["actions"], r1["rollouts"][0]["actions"])  # own action noise
    assert not torch.equal(r0["rollouts"][0]["rewards"], r1["rollouts"][0]["rewards"])  # own worlds
    assert r0["summary"]["update"] == r1["summary"]["update"] == 1
    assert torch.equal(r0["params"], r1["params"])  # the same networks (and normalisers) after the update
    assert r0["summary"]["env_steps"] == 8 * 2 * WORLD  # all ranks' worlds count
    # logged statistics are reduced over ranks: the same row on both
    for k in ("loss/policy", "loss/kl", "episode/count", "lr"):
        assert r0["last"][k] == r1["last"][k], k
    run_dir = tmp_path / "ddp"
    assert (run_dir / "checkpoint.pt").is_file()
    rows = (run_dir / "progress.csv").read_text().strip().splitlines()
    assert len(rows) == 2  # header + one update, written by rank 0 alone
    # the checkpoint resumes in a single process (any N): its networks load into a fresh agent
    payload = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    agent = tt.ActorCritic.from_description(payload["model"])
    agent.load_state_dict(payload["agent"])
    assert torch.equal(flat_state(agent), r0["params"])


# ----------------------------------------------------------------------------------------------------------------------
# 3. The student's distillation update on synthetic sequences


def student_worker(rank: int, port: int, out_dir: str) -> None:
    import train_student as ts
    from models import StudentNetCfg, StudentPolicy
    as_torchrun(rank, port)
    init_distributed()
    cfg = ts.resolve(ts.StudentCfg(device="cpu", num_envs=4, num_minibatches=2, horizon=4, seq_len=2, depth_width=16,
                                   depth_height=12))
    T, N, A = cfg.horizon, cfg.num_envs, 3
    torch.manual_seed(100 + rank)
    student = StudentPolicy({"depth": (1, 12, 16), "proprio": 6}, A, StudentNetCfg())
    broadcast_module_(student)
    optimizer = torch.optim.Adam(student.parameters(), lr=cfg.lr)
    g = torch.Generator().manual_seed(rank)  # different data per rank
    buf = {"depth": (torch.rand(T, N, 1, 12, 16, generator=g) * 3).half(), "proprio": torch.randn(T, N, 6, generator=g),
           "starts": torch.zeros(T, N, dtype=torch.bool), "label": torch.randn(T, N, A, generator=g),
           "aux_target": torch.randn(T, N, 3, generator=g),
           "h0": torch.zeros(T // cfg.seq_len, student.trunk.state_size, N, cfg.net.rnn_hidden)}
    stats = ts.update(student, optimizer, buf, torch.ones(A), cfg, torch.Generator().manual_seed(0))
    student.proprio_normalizer.update(buf["proprio"])
    torch.save({"params": flat_state(student), "label": buf["label"], "stats": stats}, os.path.join(out_dir, f"s{rank}.pt"))
    torch.distributed.destroy_process_group()


def test_student_update_keeps_ranks_identical(tmp_path):
    mp.spawn(student_worker, args=(free_port(), str(tmp_path)), nprocs=WORLD, join=True)
    r0, r1 = (torch.load(tmp_path / f"s{r}.pt") for r in range(WORLD))
    assert not torch.equal(r0["label"], r1["label"])
    assert torch.equal(r0["params"], r1["params"])  # weights and the merged proprio normaliser
    assert r0["stats"] == r1["stats"]  # logged losses averaged over ranks
