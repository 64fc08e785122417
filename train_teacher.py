"""PPO teacher for catching: recurrent (GRU) actor-critic with a privileged critic, on thousands of parallel worlds.

Run (GPU machine, the paper's set-up, 30-minute budget):
    python train_teacher.py --name teacher_v1
Two commands of under 10 minutes making one 19-minute run (--max-minutes is the whole run's budget, resumed
time included; the loop stops before an update that would overrun it):
    python train_teacher.py --name teacher_v1 --max-minutes 9.5
    python train_teacher.py --resume runs/teacher_v1/checkpoint.pt --max-minutes 19   # counters, curves, curricula, RNG
CPU smoke run (switches to 16 worlds and a short horizon by itself when there is no CUDA):
    python train_teacher.py --max-updates 3 --bench-every 0
Several GPUs of one host (num_envs is per process; gradients, normalisers, KL and logged statistics are averaged over
the ranks; rank 0 alone logs, checkpoints and benchmarks; a checkpoint resumes with any number of processes):
    torchrun --nproc_per_node=4 train_teacher.py --name teacher_4gpu
Every option: python train_teacher.py --help. On --resume the saved config is the default and flags override it.

Layout: TeacherCfg, then the pieces in the order a PPO iteration uses them (make_env/make_agent, rollout storage,
collect_rollout, compute_gae, ppo_update, run_benchmark), checkpoint/log helpers, and train(), the loop.
Outputs in runs/<name>/: checkpoint.pt (latest), best.pt (best benchmark), progress.csv, TensorBoard events,
learning_curve.png, config.json, git.txt.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import random
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from env import BLOWUP_CAUSES, CatchEnvCfg, saved_env_cfg
from models import (shutdown_distributed, TEACHER_FORMAT, ActorCritic, ActorCriticCfg, CheckpointError, all_reduce_grads_, all_reduce_mean_,
                    all_reduce_sum_, broadcast_module_, broadcast_object, capture_rng_state, config_from_args,
                    dataclass_from_dict, init_distributed, is_main, load_checkpoint, load_state_checked, reset_hidden,
                    restore_rng_state, run_dir_for, save_checkpoint, warn_if_budget_spent, world_size)


@dataclass
class TeacherCfg:
    # --- run ---
    name: str = ""  # run directory under log_dir; "" -> teacher_<YYYYmmdd-HHMMSS>
    log_dir: str = "runs"  # parent of run directories (git-ignored)
    seed: int = 0  # seeds python, numpy, torch before the env is built (IsaacLab #904: seeding after is too late);
    #                rank r of a torchrun run uses seed + r for its env and action noise
    device: str | None = None  # "cuda:0" | "cpu"; None -> cuda:0 when available, else cpu with a warning; under
    #                            torchrun each rank uses cuda:LOCAL_RANK (or cpu)
    resume: str | None = None  # checkpoint to continue: counters, curves, optimiser, normalisers, curricula, RNG
    view: bool = False  # serve the live simulation in the browser (viewer.py, viser on 127.0.0.1:8080)
    # --- budget (both count the whole run, resumed parts included) ---
    max_minutes: float | None = 30.0  # wall-clock budget of the whole run in minutes, env build and (cold) kernel
    #                                   compile included; a resumed run counts the time already spent. Paper: ~30 min
    max_updates: int | None = None  # PPO updates; None -> no limit
    # --- rollout ---
    num_envs: int | None = None  # parallel worlds per process; None -> 8192 on CUDA (paper), 16 on CPU (smoke runs)
    horizon: int | None = None  # rollout steps per world per update (T); None -> 32 on CUDA (LEAP_Hand_Sim), 16 on CPU
    reward_scale: float = 0.01  # rewards are multiplied by this before GAE; rl_games AllegroHand / LEAP_Hand_Sim 0.01
    bootstrap_timeouts: bool = False  # False: the time limit ends the hold phase, a true end. True: add gamma*V there
    stagger_first_throws: bool = True  # spread the worlds' first throws over one episode at a start or resume
    #   (env.reset(stagger)): all at once, the first updates finish only failures, then a burst of catches, and the
    #   rate swings for ~25 updates (GPU, docs/benchmarks.md "A thirteenth resume"); a held-back world's GRU state
    #   stays zero until its normal wait begins
    warmup_rollouts: int = 0  # rollouts collected and thrown away after the env's (re)start, before the first update:
    #   the first rollouts of a start or resume finish only the episodes that failed early, and their update's KL ran
    #   1.0-1.8x the run's, cutting the lr at every resume since update 2113 (docs/benchmarks.md "A twenty-second
    #   resume"); each costs a rollout's env-steps (counted in env_steps) and no update
    # --- PPO ---
    epochs: int = 5  # passes over each rollout; LEAP_Hand_Sim / AllegroHand mini_epochs 5
    num_minibatches: int | None = None  # None -> 8 on CUDA (8192*32/8 = 32768 samples, LEAP/AllegroHand), 2 on CPU
    seq_len: int = 16  # TBPTT length in steps; DeXtreme / DexPBT seq_length 16; must divide horizon
    gamma: float = 0.99  # discount per control step; rl_games / rsl_rl 0.99
    lam: float = 0.95  # GAE lambda; rl_games tau / rsl_rl 0.95
    clip: float = 0.2  # PPO ratio clip epsilon; rl_games e_clip 0.2
    value_clip: float | None = 0.2  # clip of the value change in normalised units (rl_games clip_value); None: off
    value_coef: float = 1.0  # weight of 0.5*(V-R)^2; rsl_rl 1.0 (separate nets: it mostly shifts the grad clip)
    entropy_coef: float = 0.0  # entropy bonus; rl_games LEAP/AllegroHand 0.0 (sigma is learned); rsl_rl 0.005
    bounds_loss_coef: float = 1e-4  # penalty on action means beyond +-bounds_soft_limit; rl_games bounds_loss_coef 1e-4
    bounds_soft_limit: float = 1.1  # rl_games soft_bound 1.1 (actions are clipped to [-1, 1] anyway)
    max_grad_norm: float = 1.0  # global gradient-norm clip; rl_games grad_norm 1, rsl_rl 1
    lr: float = 5e-4  # initial Adam lr; rl_games AllegroHand 5e-4. A resume continues the checkpoint's own (adapted) lr
    lr_schedule: str = "adaptive"  # "adaptive": KL-driven (rl_games AdaptiveScheduler) | "fixed"
    desired_kl: float = 0.016  # target KL(old||new) per epoch; rl_games kl_threshold 0.016 (0.008 did better late on)
    #   resumed from update 2112, 0.008 rose 2.1 points of training success per 100 updates, 0.016 0.8, 0.032 0.1
    #   (docs/benchmarks.md "A fourteenth resume")
    lr_factor: float = 1.5  # lr /= this when KL > 2*desired_kl, *= this when KL < desired_kl/2; rl_games 1.5
    lr_min: float = 1e-6  # rl_games AdaptiveScheduler min_lr
    lr_max: float = 1e-2  # rl_games AdaptiveScheduler max_lr
    adam_eps: float = 1e-8  # rl_games Adam eps
    # --- checkpoints, evaluation, logging ---
    checkpoint_every: int = 50  # updates between checkpoints (also at the end and on Ctrl-C)
    bench_every: int = 25  # updates between benchmark evaluations (25 fixed tosses, deterministic); 0 -> never
    bench_toss_file: str = "assets/benchmark_tosses.json"  # the 25 fixed throws (CatchEnvCfg.toss_file)
    # --- network (models.ActorCriticCfg; flags --model.<field>) ---
    model: ActorCriticCfg = field(default_factory=ActorCriticCfg)
    # --- environment (env.CatchEnvCfg: the paper's set-up; flags --env.<field>, e.g. --env.speed 0.5 4; its seed
    #     is replaced by --seed + rank) ---
    env: CatchEnvCfg = field(default_factory=CatchEnvCfg)


CHECKPOINT_FORMAT = TEACHER_FORMAT
CHECKPOINT_KEYS = ("format", "agent", "model", "optimizer", "env", "update", "env_steps", "wall_s", "rng", "config")
# what --resume needs: a committed checkpoint (checkpoints/teacher.pt) is slimmed of the optimiser and the RNG states, and
# resuming it restarts Adam's moments at the saved KL-adapted lr ("lr"; --lr for a checkpoint older than that key)
# and the RNGs from --seed
RESUME_KEYS = tuple(k for k in CHECKPOINT_KEYS if k not in ("optimizer", "rng"))


def resolve_cfg(cfg: TeacherCfg, env=None) -> TeacherCfg:
    """Fill the device-dependent None fields and check the sizes fit together."""
    if env is not None:  # a given env fixes device and size
        cfg = dataclasses.replace(cfg, device=str(env.device), num_envs=env.num_envs,
                                  env=getattr(env, "cfg", cfg.env))  # the config saved with the run is the env's
    if cfg.device is None:
        cfg = dataclasses.replace(cfg, device="cuda:0" if torch.cuda.is_available() else "cpu")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"--device {cfg.device} asked for, but torch {torch.__version__} sees no CUDA device")
    on_gpu = cfg.device.startswith("cuda")
    small = {k: v for k, v in dict(num_envs=16, horizon=16, num_minibatches=2).items() if getattr(cfg, k) is None}
    if not on_gpu and small:
        print(f"WARNING: no CUDA device: training on the CPU with a small configuration {small} "
              "(set --num-envs/--horizon/--num-minibatches to override). Fine for smoke tests, not for results.",
              file=sys.stderr)
    defaults = dict(num_envs=8192, horizon=32, num_minibatches=8) if on_gpu else dict(num_envs=16, horizon=16,
                                                                                      num_minibatches=2)
    cfg = dataclasses.replace(cfg, **{k: v for k, v in defaults.items() if getattr(cfg, k) is None})
    if cfg.horizon % cfg.seq_len:
        raise ValueError(f"seq_len {cfg.seq_len} must divide horizon {cfg.horizon} (sequences are cut at chunk starts)")
    num_sequences = cfg.num_envs * (cfg.horizon // cfg.seq_len)
    if num_sequences % cfg.num_minibatches:
        raise ValueError(f"num_minibatches {cfg.num_minibatches} must divide the {num_sequences} sequences per "
                         f"rollout (num_envs {cfg.num_envs} x horizon/seq_len {cfg.horizon // cfg.seq_len})")
    if cfg.lr_schedule not in ("adaptive", "fixed"):
        raise ValueError(f"lr_schedule must be 'adaptive' or 'fixed', got {cfg.lr_schedule!r}")
    if cfg.warmup_rollouts < 0:
        raise ValueError(f"--warmup-rollouts: a count of rollouts, 0 or more, got {cfg.warmup_rollouts}")
    return cfg


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)  # also seeds every CUDA device


# ----------------------------------------------------------------------------------------------------------------------
# Environment and agent


def make_env(cfg: TeacherCfg, rank: int = 0):
    """cfg.env (the paper's set-up unless --env.<field> says otherwise) with cfg.num_envs worlds, seeded --seed + rank."""
    from env import CatchEnv
    return CatchEnv(cfg.num_envs, device=cfg.device, cfg=dataclasses.replace(cfg.env, seed=cfg.seed + rank))


def make_bench_env(cfg: TeacherCfg, env):
    """25-world benchmark env with the training env's settings and the fixed tosses; None if the file is missing."""
    if not os.path.isfile(cfg.bench_toss_file):
        warnings.warn(f"benchmark toss file {cfg.bench_toss_file!r} not found: benchmark disabled")
        return None
    from env import CatchEnv
    base = getattr(env, "cfg", None) or cfg.env
    return CatchEnv(25, device=cfg.device, cfg=dataclasses.replace(base, toss_file=cfg.bench_toss_file))


def make_agent(cfg: TeacherCfg, env) -> tuple[ActorCritic, torch.optim.Optimizer]:
    agent = ActorCritic(env.obs_dims, env.num_actions, cfg.model).to(cfg.device)
    optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
    return agent, optimizer


def attach_viewer(env, agent, cfg: TeacherCfg):
    """--view: a browser viewer of a handful of worlds (viewer.py); the rollout calls .update(env, done, info)."""
    import viewer
    return viewer.attach(env, cfg)


# ----------------------------------------------------------------------------------------------------------------------
# Rollout storage: (T, N, ...) tensors on the env's device, allocated once and written by step index


def make_rollout_buffer(cfg: TeacherCfg, env, agent: ActorCritic) -> dict:
    T, N, dev = cfg.horizon, env.num_envs, cfg.device
    hidden = agent.initial_hidden(N, dev)
    shape = lambda d: d if isinstance(d, tuple) else (d,)  # vector size or image shape
    return {
        "obs": {k: torch.zeros(T, N, *shape(agent.obs_dims[k]), device=dev) for k in agent_obs_keys(agent, env)},
        "episode_starts": torch.zeros(T, N, dtype=torch.bool, device=dev),  # obs[t] is a new episode's first obs
        "hidden0": {k: torch.zeros(T // cfg.seq_len, *h.shape, device=dev) for k, h in hidden.items()},  # per chunk
        "actions": torch.zeros(T, N, env.num_actions, device=dev),  # the unclipped Gaussian samples
        "log_probs": torch.zeros(T, N, device=dev),
        "values": torch.zeros(T, N, device=dev),  # in scaled reward units
        "rewards": torch.zeros(T, N, device=dev),  # env reward * reward_scale
        "dones": torch.zeros(T, N, dtype=torch.bool, device=dev),  # episode ended at step t (terminal or time-out)
        "time_outs": torch.zeros(T, N, dtype=torch.bool, device=dev),
        # False where the world waited for its throw (env info["waiting"]): the action had no effect, so it is
        # left out of the policy loss
        "acted": torch.ones(T, N, dtype=torch.bool, device=dev),
        "last_value": torch.zeros(N, device=dev),  # V(s_T) for the bootstrap
        # "advantages", "returns": (T, N), set from compute_gae() before ppo_update()
    }


def agent_obs_keys(agent: ActorCritic, env) -> list[str]:
    """The observations the agent's encoders read (others, e.g. the student's "proprio", are not stored)."""
    keys = []
    for trunk in (agent.actor, agent.critic):
        keys += list(getattr(trunk.encoder, "keys", env.obs_dims.keys()))
    return list(dict.fromkeys(keys))


def start_cursor(env, agent: ActorCritic, stagger: bool = False) -> dict:
    """Where the rollout continues from: current obs, recurrent state, and per-world episode accumulators."""
    obs = env.reset(stagger=stagger)
    N, dev = env.num_envs, obs["policy"].device
    return {"obs": obs, "hidden": agent.initial_hidden(N, dev),
            "episode_start": torch.ones(N, dtype=torch.bool, device=dev),
            "ep_return": torch.zeros(N, device=dev), "ep_length": torch.zeros(N, device=dev)}


@torch.no_grad()
def collect_rollout(env, agent: ActorCritic, buf: dict, cursor: dict, cfg: TeacherCfg, viewer=None):
    """Step all worlds cfg.horizon times, filling buf; returns (cursor, stats) with stats as device tensors.

    No host sync in this loop: episode bookkeeping is masked sums on the device. (A sync can still hide inside
    env.step; that is the env's business.)
    """
    obs, hidden, starts = cursor["obs"], cursor["hidden"], cursor["episode_start"]
    ep_return, ep_length = cursor["ep_return"], cursor["ep_length"]
    dev = ep_return.device
    zero = lambda: torch.zeros((), device=dev)
    stats = {"episodes": zero(), "successes": zero(), "return_sum": zero(), "length_sum": zero(), "blowups": zero(),
             "overflows": zero(), "unconverged": zero()}
    blowup_causes = torch.zeros(len(BLOWUP_CAUSES), device=dev)  # worlds per cause, split into stats after the loop
    episode_sums: dict[str, torch.Tensor] = {}
    info = {}
    for t in range(cfg.horizon):
        hidden = reset_hidden(hidden, starts)  # worlds whose episode ended last step start from a zero state
        if t % cfg.seq_len == 0:  # TBPTT chunks start from the state the rollout had there
            for k, h in hidden.items():
                buf["hidden0"][k][t // cfg.seq_len].copy_(h)
        for k, o in buf["obs"].items():
            o[t].copy_(obs[k])
        buf["episode_starts"][t].copy_(starts)

        action, log_prob, value, hidden = agent.act(obs, hidden)
        obs, reward, done, info = env.step(action.clamp(-1.0, 1.0))

        buf["actions"][t].copy_(action)
        buf["log_probs"][t].copy_(log_prob)
        buf["values"][t].copy_(value)
        buf["rewards"][t].copy_(reward * cfg.reward_scale)
        buf["dones"][t].copy_(done)
        buf["time_outs"][t].copy_(info["time_out"])
        if "waiting" in info:
            buf["acted"][t].copy_(~info["waiting"])

        ep_return += reward
        ep_length += 1
        stats["episodes"] += done.sum()
        stats["successes"] += (done & info["success"]).sum()
        stats["return_sum"] += torch.where(done, ep_return, 0.0).sum()
        stats["length_sum"] += torch.where(done, ep_length, 0.0).sum()
        stats["blowups"] += info["blowups"]
        if "blowup_causes" in info:
            blowup_causes += info["blowup_causes"]
        if "overflow" in info:
            stats["overflows"] += info["overflow"]
        if "solver_unconverged" in info:
            stats["unconverged"] += info["solver_unconverged"]
        for k, v in info["episode"].items():
            episode_sums[k] = episode_sums.get(k, zero()) + torch.where(done, v.float(), 0.0).sum()
        # a world whose first throw is held back (env.reset(stagger)) starts afresh at every step until its normal wait
        starts = done | info["held_back"] if "held_back" in info else done.clone()  # (the env may reuse `done`)
        ep_return.masked_fill_(starts, 0.0)
        ep_length.masked_fill_(starts, 0.0)
        if viewer is not None:
            viewer.update(env, done, info)

    # Bootstrap value of the state after the last step. Its new critic state is discarded: the next rollout's
    # first act() recomputes it from `hidden` (rsl_rl PR #206 is the bug of keeping it).
    buf["last_value"].copy_(agent.value(obs, reset_hidden(hidden, starts))[0])
    stats.update({f"blowups_{name}": n for name, n in zip(BLOWUP_CAUSES, blowup_causes.unbind())})
    stats["episode_sums"] = episode_sums
    stats["curriculum"] = info.get("curriculum", {})
    cursor = {"obs": obs, "hidden": hidden, "episode_start": starts, "ep_return": ep_return, "ep_length": ep_length}
    return cursor, stats


# ----------------------------------------------------------------------------------------------------------------------
# Advantages


def compute_gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, last_value: torch.Tensor,
                gamma: float, lam: float, time_outs: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over a (T, N) rollout. Returns (advantages, returns), both (T, N).

    dones[t]: the episode ended at step t (obs t+1 already belongs to the next episode), so nothing flows across it.
    time_outs (only when bootstrapping time-outs): the env resets before we see the final state, so V(s_{t+1}) is
    approximated by V(s_t) and folded into the reward: r_t += gamma * V(s_t) (rsl_rl ppo.py does the same).
    """
    if time_outs is not None:
        rewards = rewards + gamma * values * time_outs
    advantages = torch.zeros_like(rewards)
    next_advantage = torch.zeros_like(last_value)
    next_value = last_value
    for t in reversed(range(rewards.shape[0])):
        not_done = (~dones[t]).to(rewards.dtype)
        # delta_t = r_t + gamma * V(s_{t+1}) * (1 - d_t) - V(s_t)
        delta = rewards[t] + gamma * next_value * not_done - values[t]
        # A_t = delta_t + gamma * lambda * (1 - d_t) * A_{t+1}
        next_advantage = delta + gamma * lam * not_done * next_advantage
        advantages[t] = next_advantage
        next_value = values[t]
    return advantages, advantages + values  # R_t = A_t + V(s_t): the value target


# ----------------------------------------------------------------------------------------------------------------------
# PPO update


def clipped_surrogate(log_ratio: torch.Tensor, advantages: torch.Tensor, mask: torch.Tensor, clip: float):
    """PPO's clipped policy loss L_clip = E[max(-A r, -A clip(r, 1-eps, 1+eps))], r = exp(log_ratio), over the steps
    where mask is 1 (those whose action reached the robot). Returns (loss, KL(old || new) k3 estimate, clip fraction);
    the last two without gradient."""
    ratio = log_ratio.exp()
    clipped = torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - clip, 1 + clip))
    loss = (clipped * mask).sum() / mask.sum().clamp_min(1.0)
    with torch.no_grad():
        kl = ((ratio - 1) - log_ratio).mean()  # k3 estimator (Schulman 2020), >= 0
        clip_frac = ((ratio - 1).abs() > clip).float().mean()
    return loss, kl, clip_frac


def clipped_value_loss(value_n: torch.Tensor, returns_n: torch.Tensor, old_values_n: torch.Tensor,
                       value_clip: float | None) -> torch.Tensor:
    """0.5 * E[max((V - R)^2, (V_clip - R)^2)], V_clip = V_old + clip(V - V_old, -c, c) (rl_games clip_value), in
    normalised value units; value_clip None: plain 0.5 * E[(V - R)^2]."""
    err = (value_n - returns_n).square()
    if value_clip is not None:
        value_clipped = old_values_n + (value_n - old_values_n).clamp(-value_clip, value_clip)
        err = torch.max(err, (value_clipped - returns_n).square())
    return 0.5 * err.mean()


def ppo_update(agent: ActorCritic, optimizer: torch.optim.Optimizer, rollout: dict, cfg: TeacherCfg,
               shuffle_rng: torch.Generator) -> dict[str, torch.Tensor]:
    """cfg.epochs passes of clipped PPO over the rollout, in minibatches of whole seq_len-step sequences.

    Also refreshes the value normaliser (first, with this rollout's returns) and the obs normalisers (last, so the
    gradient steps see the normalisation that collected the data: the ratio starts at exactly 1). Under torchrun the
    gradients, the KL and the normaliser batches are reduced over ranks, so all ranks keep identical networks;
    advantages are normalised per rank (as rl_games multi-GPU). shuffle_rng is a
    CPU generator of its own, so action sampling does not move the minibatch order (checkpointed with the rest).
    Returns the update's means as 0-dim device tensors; the only host syncs are the KL reads for the lr (one per epoch).
    """
    T, N = rollout["rewards"].shape
    L = cfg.seq_len
    C = T // L  # chunks per world
    S = C * N  # sequences; sequence c*N + n is world n's chunk c
    per_mb = S // cfg.num_minibatches

    def to_sequences(x):  # (T, N, ...) -> (L, S, ...)
        return x.reshape(C, L, N, *x.shape[2:]).transpose(0, 1).reshape(L, S, *x.shape[2:])

    obs = {k: to_sequences(v) for k, v in rollout["obs"].items()}
    hidden0 = {k: h.transpose(0, 1).reshape(h.shape[1], S, h.shape[3])  # (C, S_rows, N, H) -> (S_rows, C*N, H)
               for k, h in rollout["hidden0"].items()}
    starts = to_sequences(rollout["episode_starts"])
    actions = to_sequences(rollout["actions"])
    old_log_probs = to_sequences(rollout["log_probs"])
    acted = to_sequences(rollout["acted"]).float() if "acted" in rollout else torch.ones_like(old_log_probs)
    advantages = to_sequences(rollout["advantages"])
    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)  # whole-batch, as rl_games
    returns = to_sequences(rollout["returns"])
    if agent.value_normalizer is not None:
        agent.value_normalizer.update(returns)
    returns_n = agent.normalize_value(returns)  # the value loss lives in normalised units (rl_games normalize_value)
    old_values_n = agent.normalize_value(to_sequences(rollout["values"]))

    dev = returns.device
    sums = {k: torch.zeros((), device=dev) for k in
            ("policy", "value", "entropy", "bounds", "kl", "clip_frac", "grad_norm")}
    for epoch in range(cfg.epochs):
        order = torch.randperm(S, generator=shuffle_rng).to(dev)
        epoch_kl = torch.zeros((), device=dev)
        for i in range(cfg.num_minibatches):
            idx = order[i * per_mb:(i + 1) * per_mb]
            ev = agent.evaluate({k: v[:, idx] for k, v in obs.items()}, {k: h[:, idx] for k, h in hidden0.items()},
                                starts[:, idx], actions[:, idx])
            policy_loss, kl, clip_frac = clipped_surrogate(ev.log_prob - old_log_probs[:, idx], advantages[:, idx],
                                                           acted[:, idx], cfg.clip)
            value_loss = clipped_value_loss(agent.normalize_value(ev.value), returns_n[:, idx], old_values_n[:, idx],
                                            cfg.value_clip)
            entropy = ev.entropy.mean()
            # soft bounds on the means (rl_games bound_loss): actions are clipped to [-1, 1], so means far outside
            # stop affecting the env while their log-probs still move
            excess = (ev.action_mean.abs() - cfg.bounds_soft_limit).clamp(min=0.0)
            bounds_loss = excess.square().sum(-1).mean()
            loss = (policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
                    + cfg.bounds_loss_coef * bounds_loss)

            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            all_reduce_grads_(agent.parameters())  # torchrun: the mean gradient over ranks (no-op in one process)
            grad_norm = torch.nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
            optimizer.step()

            epoch_kl += kl
            for k, v in (("policy", policy_loss), ("value", value_loss), ("entropy", entropy),
                         ("bounds", bounds_loss), ("kl", kl), ("grad_norm", grad_norm), ("clip_frac", clip_frac)):
                sums[k] += v.detach()
        if cfg.lr_schedule == "adaptive":
            # rl_games AdaptiveScheduler, once per epoch on the epoch's mean KL (rl_games 'standard' schedule);
            # per minibatch would need a host sync per minibatch. This .item() is the update's one sync per epoch.
            # Averaged over ranks, so every rank takes the same lr step.
            mean_kl = all_reduce_mean_(epoch_kl / cfg.num_minibatches).item()
            for group in optimizer.param_groups:
                if mean_kl > 2.0 * cfg.desired_kl:
                    group["lr"] = max(group["lr"] / cfg.lr_factor, cfg.lr_min)
                elif mean_kl < 0.5 * cfg.desired_kl:
                    group["lr"] = min(group["lr"] * cfg.lr_factor, cfg.lr_max)

    agent.update_obs_normalizers(rollout["obs"])
    n = cfg.epochs * cfg.num_minibatches
    stats = {f"loss/{k}": v / n for k, v in sums.items()}
    stats["policy/std"] = agent._log_std().exp().mean().detach()
    stats["value/return_mean"] = returns.mean()
    stats["value/explained_variance"] = explained_variance(rollout["values"], rollout["returns"])
    return stats


def explained_variance(values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """1 - Var(R - V) / Var(R) over the rollout, with the values that collected it (CleanRL's diagnostic): 1 when the
    critic predicts the GAE targets, 0 when it does no better than their mean, negative when worse. A 0-dim tensor
    (nan for targets without spread), so logging it costs no host sync."""
    spread = returns.var()
    return torch.where(spread > 0, 1.0 - (returns - values).var() / spread, torch.full_like(spread, float("nan")))


# ----------------------------------------------------------------------------------------------------------------------
# Benchmark: the 25 fixed tosses, deterministic actions


@torch.no_grad()
def run_benchmark(agent: ActorCritic, bench_env) -> torch.Tensor:
    """Success rate (0-dim device tensor) over the bench env's worlds; each world's first episode counts.
    A world that never finishes within max_episode_steps (should not happen) counts as a failure."""
    obs = bench_env.reset()
    n = bench_env.num_envs
    dev = obs["policy"].device
    hidden = agent.initial_hidden(n, dev)
    finished = torch.zeros(n, dtype=torch.bool, device=dev)
    succeeded = torch.zeros(n, dtype=torch.bool, device=dev)
    for _ in range(bench_env.max_episode_steps):
        action, hidden = agent.act_deterministic(obs, hidden)
        obs, _, done, info = bench_env.step(action.clamp(-1.0, 1.0))
        succeeded |= done & ~finished & info["success"]
        finished |= done
        hidden = reset_hidden(hidden, done)
    return succeeded.float().mean()


# ----------------------------------------------------------------------------------------------------------------------
# Checkpoints, logs, plots


def make_checkpoint(cfg: TeacherCfg, agent: ActorCritic, optimizer, env, shuffle_rng: torch.Generator,
                    counters: dict) -> dict:
    """Everything the next update depends on, as plain data (see models.save_checkpoint)."""
    return {
        "format": CHECKPOINT_FORMAT,
        "agent": agent.state_dict(),  # networks + obs/value normalisers (buffers)
        "model": agent.describe(),  # obs_dims, num_actions, ActorCriticCfg: rebuild with ActorCritic.from_description
        "optimizer": optimizer.state_dict(),  # includes the current (KL-adapted) lr
        "lr": float(optimizer.param_groups[0]["lr"]),  # that lr again, for a slimmed checkpoint (no optimiser)
        "env": env.state_dict(),  # curricula, env RNG
        "update": int(counters["update"]),
        "env_steps": int(counters["env_steps"]),
        "wall_s": float(counters["wall_s"]),
        "best_benchmark": float(counters.get("best_benchmark", -1.0)),
        "rng": {**capture_rng_state(), "shuffle": shuffle_rng.get_state()},
        "config": dataclasses.asdict(cfg),
        "git_commit": git_commit(),
    }


def restore_checkpoint(payload: dict, path: str, agent: ActorCritic, optimizer, env, shuffle_rng: torch.Generator,
                       restore_rng: bool = True) -> dict:
    """Load a make_checkpoint() payload into live objects; returns the counters. Raises CheckpointError."""
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {path!r} has format {payload.get('format')!r}, expected "
                              f"{CHECKPOINT_FORMAT!r} (is it a teacher checkpoint?)")
    load_state_checked(agent, payload["agent"], path, "agent")
    if "optimizer" in payload:  # absent from a slimmed checkpoint (RESUME_KEYS): Adam starts afresh
        load_state_checked(optimizer, payload["optimizer"], path, "optimizer")
    elif "lr" in payload:  # ...at the KL-adapted lr it stopped at, as the full optimiser state would (not at --lr:
        # fresh Adam moments at the initial 5e-4 push every weight by ~lr in the first step, a KL spike)
        for group in optimizer.param_groups:
            group["lr"] = float(payload["lr"])
    try:
        env.load_state_dict(payload["env"])
    except Exception as e:
        raise CheckpointError(f"checkpoint {path!r}: env.load_state_dict failed: {type(e).__name__}: {e}") from None
    if restore_rng and "rng" in payload:
        restore_rng_state(payload["rng"])
        shuffle_rng.set_state(payload["rng"]["shuffle"].cpu())
    return {"update": payload["update"], "env_steps": payload["env_steps"], "wall_s": payload["wall_s"],
            "best_benchmark": payload.get("best_benchmark", -1.0)}


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=os.path.dirname(os.path.abspath(__file__)))
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def write_run_info(run_dir: str, cfg: TeacherCfg) -> None:
    """config.json and git.txt (commit + diff of the working tree), so a curve can be traced to its code."""
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump(dataclasses.asdict(cfg), f, indent=2)
    try:
        here = os.path.dirname(os.path.abspath(__file__))
        diff = subprocess.run(["git", "diff", "HEAD"], capture_output=True, text=True, timeout=10, cwd=here).stdout
    except (OSError, subprocess.SubprocessError):
        diff = ""
    with open(os.path.join(run_dir, "git.txt"), "w") as f:
        f.write(f"commit {git_commit() or 'unknown'}\n\n{diff}")


class CsvLog:
    """progress.csv, one row per update. New keys rewrite the file with a wider header (rare: benchmark and
    curriculum keys are present from the first row on), so no column is silently dropped. Rows read back on resume
    stay the strings they were, so rewriting does not reformat them."""

    def __init__(self, path: str, keep_until_update: int | None = None):
        self.path = path
        self.rows: list[dict] = []
        if keep_until_update is not None and os.path.isfile(path):
            with open(path, newline="") as f:
                # rows logged after the checkpoint we resume from belong to a lost future: drop them
                self.rows = [r for r in csv.DictReader(f) if float(r["update"]) <= keep_until_update]
        self.fields = list(dict.fromkeys(k for r in self.rows for k in r))
        self._rewrite()

    def _rewrite(self):
        with open(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields, restval="")
            w.writeheader()
            w.writerows(self.rows)

    def append(self, row: dict):
        self.rows.append(row)
        if any(k not in self.fields for k in row):
            self.fields += [k for k in row if k not in self.fields]
            self._rewrite()
            return
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.fields, restval="").writerow(row)


def plot_learning_curves(rows: list[dict], path: str) -> None:
    """2x2 PNG: success rate and return against env-steps (top) and against wall time (bottom)."""
    if not rows:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = lambda k: np.array([float(r.get(k) or math.nan) for r in rows], dtype=float)  # CSV strings or numbers
    steps, minutes = col("env_steps") / 1e6, col("wall_s") / 60.0
    restart = np.flatnonzero((col("perf/process_start") == 1) & (col("update") > 1))
    gap = lambda v: np.insert(v, restart, math.nan)  # no line across a resume (its env build, episodes restarted)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharey="col")
    for row_axes, x, xlabel in ((axes[0], steps, "env steps (M)"), (axes[1], minutes, "wall time (min)")):
        ax = row_axes[0]
        ax.plot(gap(x), gap(col("success_rate")), lw=1, label="training episodes")
        for mode, style in (("underhand", ":"), ("overhand", "-.")):  # the per-mode curricula's running rates
            ema = col(f"curriculum/success_ema/{mode}")
            if np.isfinite(ema).any():
                ax.plot(gap(x), gap(ema), style, lw=1, label=f"{mode} (curriculum EMA)")
        bench = col("benchmark/success_rate")
        ok = np.isfinite(bench)
        if ok.any():
            ax.plot(x[ok], bench[ok], "o-", ms=3, label="benchmark (25 tosses)")
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("success rate")
        row_axes[1].plot(gap(x), gap(col("episode/return")), lw=1)
        row_axes[1].set_ylabel("episode return")
        resumes = x[restart]
        for a in row_axes:
            a.set_xlabel(xlabel)
            a.grid(alpha=0.3)
            for i, xr in enumerate(resumes):  # every world restarted its episode: the first rows after are skewed
                a.axvline(xr, color="grey", ls="--", lw=0.8, label="resumed" if i == 0 and a is ax else None)
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def reduce_stats(rollout_stats: dict, update_stats: dict) -> tuple[dict, dict]:
    """torchrun: the rollout's counts and sums summed over ranks (so rates are global), the curriculum values and
    update means averaged; one all-reduce. Identity in a single process."""
    dev = rollout_stats["episodes"].device
    sums = {k: v for k, v in rollout_stats.items() if isinstance(v, torch.Tensor)}
    sums.update({f"episode_sums/{k}": v for k, v in rollout_stats["episode_sums"].items()})
    means = {f"curriculum/{k}": torch.as_tensor(v, dtype=torch.float32, device=dev).mean()
             for k, v in rollout_stats["curriculum"].items()}
    means.update(update_stats)
    n_sums = len(sums)
    flat = torch.stack([v.detach().float().reshape(()) for v in list(sums.values()) + list(means.values())])
    flat = all_reduce_sum_(flat)
    flat[n_sums:] /= world_size()
    out = dict(zip(list(sums) + list(means), flat.unbind()))
    rollout = {k: out[k] for k in sums if "/" not in k}
    rollout["episode_sums"] = {k: out[f"episode_sums/{k}"] for k in rollout_stats["episode_sums"]}
    rollout["curriculum"] = {k: out[f"curriculum/{k}"] for k in rollout_stats["curriculum"]}
    return rollout, {k: out[k] for k in update_stats}


def log_row(counters: dict, rollout_stats: dict, update_stats: dict, optimizer, bench, perf: dict) -> dict:
    """The update's one log dict: device values stacked and copied to the host in a single transfer."""
    episodes = rollout_stats["episodes"]
    device_part = {
        "success_rate": rollout_stats["successes"] / episodes,  # NaN when no episode ended in this rollout
        "benchmark/success_rate": bench if bench is not None else torch.full((), math.nan, device=episodes.device),
        "episode/count": episodes,
    }
    for k, v in rollout_stats["episode_sums"].items():
        device_part[f"episode/{k}"] = v / episodes
    device_part.setdefault("episode/return", rollout_stats["return_sum"] / episodes)  # unscaled env reward
    device_part.setdefault("episode/length", rollout_stats["length_sum"] / episodes)  # steps
    for k, v in rollout_stats["curriculum"].items():
        device_part[f"curriculum/{k}"] = torch.as_tensor(v, dtype=torch.float32, device=episodes.device).mean()
    device_part.update(update_stats)
    device_part["perf/blowups"] = rollout_stats["blowups"]  # worlds reset because their physics went non-finite
    for name in BLOWUP_CAUSES:  # ... or too fast: which way (one world may count under several)
        device_part[f"perf/blowups/{name}"] = rollout_stats[f"blowups_{name}"]
    device_part["perf/solver_overflows"] = rollout_stats["overflows"]  # world-steps past njmax/nconmax (env info)
    device_part["perf/solver_unconverged"] = rollout_stats["unconverged"]  # world-steps at the solver's iteration cap
    keys = list(device_part)
    values = torch.stack([v.detach().float().reshape(()) for v in device_part.values()]).tolist()  # the one copy
    row = {"update": counters["update"], "env_steps": counters["env_steps"], "wall_s": counters["wall_s"]}
    row.update(zip(keys, values))
    row["lr"] = optimizer.param_groups[0]["lr"]
    row.update(perf)
    return row


# ----------------------------------------------------------------------------------------------------------------------
# The loop


def train(cfg: TeacherCfg, env=None, bench_env=None) -> dict:
    """Train (or resume, cfg.resume) until the update or wall-clock budget is spent or Ctrl-C.

    env / bench_env: pass environments to train on (tests, toy tasks); by default the paper's CatchEnv and its
    25-toss benchmark are built. Returns a summary: run_dir, checkpoint, update, env_steps, wall_s, stopped_by,
    last (the last log row), best_benchmark.
    """
    start = time.time()
    # torchrun: one process per device; WORLD_SIZE 1 (plain python) leaves everything as it was
    rank, world, _, rank_device = init_distributed()
    main_rank = is_main()
    if world > 1 and env is None and (cfg.device is None or cfg.device.startswith("cuda")):
        cfg = dataclasses.replace(cfg, device=rank_device)  # cuda:LOCAL_RANK
    cfg = resolve_cfg(cfg, env)
    seed_everything(cfg.seed + rank)  # each rank its own action noise and env RNG
    resume = load_checkpoint(cfg.resume, cfg.device, RESUME_KEYS) if cfg.resume else None  # each rank loads it
    if resume is not None and main_rank and not {"optimizer", "rng"} <= set(resume):
        restart_lr = f"its saved lr {resume['lr']:g}" if "lr" in resume else f"--lr {cfg.lr:g}"
        restarts = {"optimizer": f"Adam restarts at {restart_lr}",
                    "rng": f"the random streams restart from --seed {cfg.seed}"}
        missing = [k for k in restarts if k not in resume]
        print(f"WARNING: {cfg.resume} holds no {' or '.join(missing)} state (a slimmed checkpoint): "
              f"{' and '.join(restarts[k] for k in missing)}; the counters, curricula and curves continue", file=sys.stderr)
    run_dir = run_dir_for(cfg.resume if resume is not None else None, cfg.log_dir, cfg.name, "teacher")
    if main_rank:
        os.makedirs(run_dir, exist_ok=True)
        write_run_info(run_dir, cfg)
    ckpt_path = os.path.join(run_dir, "checkpoint.pt")

    if env is None:
        env = make_env(cfg, rank)
    if bench_env is None and cfg.bench_every > 0 and main_rank:
        bench_env = make_bench_env(cfg, env)
    agent, optimizer = make_agent(cfg, env)
    broadcast_module_(agent)  # rank 0's initial weights everywhere (each rank drew its own from seed + rank)
    shuffle_rng = torch.Generator().manual_seed(cfg.seed)  # common to all ranks: the minibatch order
    counters = {"update": 0, "env_steps": 0, "wall_s": 0.0, "best_benchmark": -1.0}
    if resume is not None:
        counters = restore_checkpoint(resume, cfg.resume, agent, optimizer, env, shuffle_rng, restore_rng=False)
        if rank > 0 and hasattr(env, "gen"):  # the checkpoint holds rank 0's env RNG: the others draw their own
            env.gen.manual_seed(cfg.seed + rank + 7919 * counters["update"])
    buf = make_rollout_buffer(cfg, env, agent)
    cursor = start_cursor(env, agent, cfg.stagger_first_throws)  # episodes restart on resume: physics is not checkpointed
    if resume is not None:
        # after env.reset(), so the resumed action noise continues the sequence the saved run would have drawn
        if rank == 0 and "rng" in resume:
            restore_rng_state(resume["rng"])
        else:  # only rank 0's RNG is saved (and none in a slimmed checkpoint): the others continue from a fresh seed
            seed_everything(cfg.seed + rank + 7919 * counters["update"])  # (so resume works with any N)
        if "rng" in resume:
            shuffle_rng.set_state(resume["rng"]["shuffle"].cpu())
        else:
            shuffle_rng.manual_seed(cfg.seed + 7919 * counters["update"])
    wall_before = counters["wall_s"]  # budget counts the resumed run's time too
    first_update = counters["update"] + 1
    viewer = attach_viewer(env, agent, cfg) if cfg.view and main_rank else None

    if main_rank:  # rank 0 alone logs and checkpoints
        from torch.utils.tensorboard import SummaryWriter
        writer = SummaryWriter(run_dir, purge_step=counters["env_steps"] + 1 if resume is not None else None)
        if resume is None:
            writer.add_text("config", "\n".join(f"    {k}: {v}" for k, v in dataclasses.asdict(cfg).items()))
        log = CsvLog(os.path.join(run_dir, "progress.csv"), counters["update"] if resume is not None else None)
    from tqdm import tqdm
    bar = tqdm(total=cfg.max_updates, initial=counters["update"], unit="upd", dynamic_ncols=True,
               desc=os.path.basename(run_dir), disable=not main_rank)

    def save(path=ckpt_path):
        if not main_rank:
            return
        save_checkpoint(path, make_checkpoint(cfg, agent, optimizer, env, shuffle_rng, counters))
        plot_learning_curves(log.rows, os.path.join(run_dir, "learning_curve.png"))

    sync = torch.cuda.synchronize if cfg.device.startswith("cuda") else (lambda: None)
    budget_s = cfg.max_minutes * 60.0 if cfg.max_minutes is not None else math.inf
    warn_if_budget_spent(wall_before, budget_s, cfg.max_minutes)
    last_iteration_s, stopped_by, row, last_success = 0.0, "", {}, math.nan
    warmups_left = cfg.warmup_rollouts
    rollout_env_steps = cfg.horizon * env.num_envs * world  # all ranks' worlds
    try:
        while True:
            counters["wall_s"] = wall_before + time.time() - start
            if cfg.max_updates is not None and counters["update"] >= cfg.max_updates:
                stopped_by = "max_updates"
            elif counters["wall_s"] + last_iteration_s > budget_s:  # stop before an update that would overrun
                stopped_by = "max_minutes"
            stopped_by = broadcast_object(stopped_by) if world > 1 else stopped_by  # rank 0's clock decides for all
            if stopped_by:
                break
            t0 = time.time()
            if warmups_left > 0:  # the worlds' episodes run on; nothing is learned from these steps
                cursor, _ = collect_rollout(env, agent, buf, cursor, cfg, viewer)
                counters["env_steps"] += rollout_env_steps
                warmups_left -= 1
                last_iteration_s = time.time() - t0  # a lower bound on an update's time, for the budget check
                if main_rank:  # through the bar, so it is not torn
                    bar.write(f"warm-up rollout {cfg.warmup_rollouts - warmups_left} of {cfg.warmup_rollouts}: "
                              f"not learned from", file=sys.stderr)
                continue
            cursor, rollout_stats = collect_rollout(env, agent, buf, cursor, cfg, viewer)
            sync()
            t1 = time.time()
            buf["advantages"], buf["returns"] = compute_gae(
                buf["rewards"], buf["values"], buf["dones"], buf["last_value"], cfg.gamma, cfg.lam,
                buf["time_outs"] if cfg.bootstrap_timeouts else None)
            update_stats = ppo_update(agent, optimizer, buf, cfg, shuffle_rng)
            sync()
            t2 = time.time()
            counters["update"] += 1
            counters["env_steps"] += rollout_env_steps
            bench = None
            if bench_env is not None and cfg.bench_every > 0 and counters["update"] % cfg.bench_every == 0:
                bench = run_benchmark(agent, bench_env)  # rank 0 only (the others have no bench_env)
            rollout_stats, update_stats = reduce_stats(rollout_stats, update_stats)  # global rates and means
            t3 = time.time()
            counters["wall_s"] = wall_before + t3 - start
            perf = {"perf/env_steps_per_s": rollout_env_steps / (t2 - t0), "perf/collect_s": t1 - t0,
                    "perf/learn_s": t2 - t1, "perf/bench_s": t3 - t2,
                    # 1 on a process's first update: the curve marks resumes (every world restarts its episode there)
                    "perf/process_start": float(counters["update"] == first_update)}
            row = log_row(counters, rollout_stats, update_stats, optimizer, bench, perf)
            if not main_rank:  # the others only train
                continue
            log.append(row)
            for k, v in row.items():
                if k != "update" and not (isinstance(v, float) and math.isnan(v)):
                    writer.add_scalar(k, v, counters["env_steps"])
            if not math.isnan(row["success_rate"]):
                last_success = row["success_rate"]
            # throw stage and objects unlocked, underhand then overhand
            stage = "/".join(f"{row[k]:.1f}" for k in ("curriculum/throw_stage/underhand",
                                                        "curriculum/throw_stage/overhand") if k in row)
            objects = "/".join(f"{row[k]:.0f}" for k in ("curriculum/objects_unlocked/underhand",
                                                          "curriculum/objects_unlocked/overhand") if k in row)
            bar.set_postfix(sps=f"{row['perf/env_steps_per_s']:.0f}", succ=f"{last_success:.2f}",
                            ret=f"{row['episode/return']:.2f}", stage=stage or "-", objects=objects or "-",
                            refresh=False)
            bar.update(1)

            if bench is not None and row["benchmark/success_rate"] > counters["best_benchmark"]:
                counters["best_benchmark"] = row["benchmark/success_rate"]
                save_checkpoint(os.path.join(run_dir, "best.pt"),
                                make_checkpoint(cfg, agent, optimizer, env, shuffle_rng, counters))
            if counters["update"] % cfg.checkpoint_every == 0:
                save()
            last_iteration_s = time.time() - t0
    except KeyboardInterrupt:
        stopped_by = "interrupt"
        print("\ninterrupted: saving a checkpoint", file=sys.stderr)
    finally:
        bar.close()
    counters["wall_s"] = wall_before + time.time() - start
    save()
    if main_rank:
        writer.close()
    return {"run_dir": run_dir, "checkpoint": ckpt_path, "update": counters["update"],
            "env_steps": counters["env_steps"], "wall_s": counters["wall_s"], "stopped_by": stopped_by,
            "last": row, "best_benchmark": counters["best_benchmark"]}


def main(argv: list[str]) -> dict:
    cfg = config_from_args(TeacherCfg, argv, description=__doc__.split("\n")[0])
    if cfg.resume:  # the saved run's config becomes the default; flags given now override it
        saved = load_checkpoint(cfg.resume, "cpu", ("config",))["config"]
        saved["env"] = saved_env_cfg(saved.get("env"))
        cfg = config_from_args(TeacherCfg, argv, defaults=dataclass_from_dict(TeacherCfg, saved))
    summary = train(cfg)
    if is_main():
        print(json.dumps({k: v for k, v in summary.items() if k != "last"}, indent=2))
    shutdown_distributed()
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
