"""Networks and shared training utilities for the catching teacher (PPO) and, later, the depth student.

Contents, in order:
  1. RunningMeanStd       - observation / value normaliser kept as module buffers (saved and exported with the policy)
  2. ActorCriticCfg       - network sizes (defaults: LEAP_Hand_Sim LeapHandRotPPO.yaml, GRU 256 + MLP 512-256-128 elu)
  3. reset_hidden         - zero the recurrent state of finished worlds
  4. ConcatEncoder, RecurrentTrunk, ActorCritic
                          - encoder -> GRU/LSTM -> MLP; the encoder is a swappable module so the student can put a
                            depth CNN in front of the same recurrent core and action head
  5. checkpoints          - save_checkpoint (atomic), load_checkpoint (weights_only, one clear CheckpointError),
                            load_state_checked, capture/restore of every RNG as plain tensors
  6. config_from_args     - argparse from a dataclass (no CLI library on the GPU machine)
  7. distributed helpers  - init_distributed, is_main, all_reduce_mean_/sum_, all_reduce_grads_, broadcast_module_
                            (torchrun: one process per GPU; all of them are no-ops in a single-process run)

Recurrent state is passed explicitly everywhere (never stored in a module): it is a dict
{"actor": (S, B, H), "critic": (S, B, H)} of plain tensors, where S = rnn_layers for a GRU and 2 * rnn_layers for an
LSTM (h stacked on top of c). The batch is always dim 1, so one function resets, stores and indexes every kind.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import math
import os
import pickle
import random
import sys
import tempfile
import textwrap
import time
import tokenize
import types
import typing
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn as nn

# ----------------------------------------------------------------------------------------------------------------------
# 1. Running normaliser


class RunningMeanStd(nn.Module):
    """Running mean/variance of a stream of vectors (Chan et al. parallel update), as module buffers.

    Kept in float64 because the count reaches ~1e9 samples in a 30-minute run (8192 worlds x 32 steps x thousands of
    updates); float32 would stop absorbing new batches. forward() casts back to the input dtype.
    """

    def __init__(self, shape: int | tuple[int, ...], clip: float | None = 5.0, epsilon: float = 1e-8):
        super().__init__()
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        self.clip = clip  # in standard deviations; rl_games / LEAP_Hand_Sim clip normalised obs to +-5
        self.epsilon = epsilon
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        # starts at 0: the first batch then replaces the (0, 1) prior outright
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """x: (..., *shape). Merge the batch statistics into the running ones (Chan, Golub, LeVeque 1979)."""
        x = x.reshape(-1, *self.mean.shape).to(torch.float64)
        batch_count = x.shape[0]
        if batch_count == 0:
            return
        batch_mean = x.mean(0)
        batch_var = x.var(0, unbiased=False)
        if world_size() > 1:  # torchrun: merge every rank's batch first, so all ranks keep the same statistics
            batch_count, batch_mean, batch_var = _global_moments(batch_count, batch_mean, batch_var)
        total = self.count + batch_count
        delta = batch_mean - self.mean
        # M2_total = M2_a + M2_b + delta^2 * n_a * n_b / n
        m2 = self.var * self.count + batch_var * batch_count + delta.square() * self.count * batch_count / total
        self.mean.add_(delta * batch_count / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        y = (x - self.mean.to(x.dtype)) / torch.sqrt(self.var.to(x.dtype) + self.epsilon)
        return y.clamp(-self.clip, self.clip) if self.clip is not None else y

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        return y * torch.sqrt(self.var.to(y.dtype) + self.epsilon) + self.mean.to(y.dtype)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.normalize(x)


# ----------------------------------------------------------------------------------------------------------------------
# 2. Network configuration


@dataclass
class ActorCriticCfg:
    rnn_type: str = "gru"  # "gru" | "lstm"; LEAP_Hand_Sim LeapHandRotPPO.yaml uses a GRU
    rnn_hidden: int = 256  # units; LEAP_Hand_Sim GRU 256
    rnn_layers: int = 1  # stacked RNN layers; LEAP_Hand_Sim 1
    rnn_layer_norm: bool = True  # LayerNorm on the RNN output; LEAP_Hand_Sim layer_norm: True
    rnn_concat_input: bool = True  # MLP reads [RNN output, encoder features]; LEAP_Hand_Sim concat_input: True
    mlp_hidden: tuple[int, ...] = (512, 256, 128)  # units after the RNN; LEAP_Hand_Sim [512, 256, 128]
    activation: str = "elu"  # "elu" | "relu" | "tanh"; LEAP_Hand_Sim / IsaacGymEnvs use elu
    asymmetric_critic: bool = True  # critic reads obs["critic"] (privileged) instead of obs["policy"]; DeXtreme-style
    critic_rnn_hidden: int = 256  # units of the critic's own RNN
    critic_mlp_hidden: tuple[int, ...] = (512, 256, 128)  # units of the critic's MLP
    init_log_std: float = 0.0  # log sigma at init, actions in [-1, 1]; rl_games sigma_init const 0 (sigma = 1)
    log_std_min: float = -5.0  # clamp: keeps the Gaussian from collapsing to a numerically singular one
    log_std_max: float = 1.0  # clamp: sigma > e is pure noise once actions are clipped to [-1, 1]
    normalize_obs: bool = True  # running obs normalisation; rl_games normalize_input (CleanRL lacks it: 4.5x worse)
    normalize_value: bool = True  # value head predicts normalised returns; rl_games normalize_value
    obs_clip: float = 5.0  # clip of normalised obs, in standard deviations; rl_games
    rnn_segments: bool = True  # PPO update: cut the stored sequences at episode starts and run all segments in one
    #                            RNN call instead of a loop over steps (the same numbers, tested): 40.1 -> 13.7 ms per
    #                            2048-sequence minibatch on an H200 (`python models.py --bench`); --no-model.rnn-segments


_ACTIVATIONS = {"elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh}


def _mlp(in_dim: int, hidden: tuple[int, ...], activation: str) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    for width in hidden:
        linear = nn.Linear(in_dim, width)
        nn.init.orthogonal_(linear.weight, math.sqrt(2))  # CleanRL layer_init: keeps activations O(1) through ELU/ReLU
        nn.init.zeros_(linear.bias)
        layers += [linear, _ACTIVATIONS[activation]()]
        in_dim = width
    return nn.Sequential(*layers), in_dim


# ----------------------------------------------------------------------------------------------------------------------
# 3. Hidden-state reset


def reset_hidden(hidden, done: torch.Tensor):
    """Zero exactly the batch rows (dim 1) where done is True; other rows are returned bit-identical.

    hidden: a (S, B, H) tensor or a dict of them. torch.where rather than multiplying by (1 - done), so a non-finite
    state in a finished world (physics blow-up) is cleared rather than turned into NaN * 0 = NaN.
    """
    if isinstance(hidden, dict):
        return {k: reset_hidden(v, done) for k, v in hidden.items()}
    return torch.where(done.view(1, -1, 1), torch.zeros((), dtype=hidden.dtype, device=hidden.device), hidden)


# ----------------------------------------------------------------------------------------------------------------------
# 4. Networks


class ConcatEncoder(nn.Module):
    """The teacher's encoder: concatenates the named (already normalised) observation vectors.

    Encoder contract (what a student's CNN encoder must also satisfy): forward(obs) takes a dict of (M, ...) tensors
    and returns (M, out_dim) features; `out_dim` is an int attribute.
    """

    def __init__(self, keys: tuple[str, ...], obs_dims: dict[str, int]):
        super().__init__()
        self.keys = tuple(keys)
        self.out_dim = sum(int(obs_dims[k]) for k in self.keys)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([obs[k] for k in self.keys], dim=-1)


class RecurrentTrunk(nn.Module):
    """encoder -> GRU/LSTM -> (LayerNorm) -> MLP on [rnn_out, features]. Produces features; heads live outside."""

    def __init__(self, encoder: nn.Module, rnn_type: str, rnn_hidden: int, rnn_layers: int, layer_norm: bool,
                 concat_input: bool, mlp_hidden: tuple[int, ...], activation: str):
        super().__init__()
        if rnn_type not in ("gru", "lstm"):
            raise ValueError(f"rnn_type must be 'gru' or 'lstm', got {rnn_type!r}")
        self.encoder = encoder
        self.rnn_type = rnn_type
        self.rnn_layers = rnn_layers
        self.rnn_hidden = rnn_hidden
        rnn_cls = nn.GRU if rnn_type == "gru" else nn.LSTM
        self.rnn = rnn_cls(encoder.out_dim, rnn_hidden, num_layers=rnn_layers)  # (T, B, F) layout
        self.norm = nn.LayerNorm(rnn_hidden) if layer_norm else nn.Identity()
        self.concat_input = concat_input
        mlp_in = rnn_hidden + (encoder.out_dim if concat_input else 0)
        self.mlp, self.out_dim = _mlp(mlp_in, tuple(mlp_hidden), activation)
        self.segments = False  # sequence(): one RNN call over episode segments instead of the step loop

    @property
    def state_size(self) -> int:
        """Rows of the state tensor: h for a GRU, h then c for an LSTM."""
        return self.rnn_layers * (2 if self.rnn_type == "lstm" else 1)

    def initial_state(self, batch_size: int, device: torch.device | str | None = None) -> torch.Tensor:
        device = device if device is not None else next(self.parameters()).device
        return torch.zeros(self.state_size, batch_size, self.rnn_hidden, device=device)

    def _rnn_step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x (B, F), state (S, B, H) -> y (B, H), new state. One call of the same nn.GRU/LSTM for act and evaluate,
        so the log-probs recomputed in the update match those of the rollout."""
        if self.rnn_type == "gru":
            y, state = self.rnn(x.unsqueeze(0), state.contiguous())
        else:
            h, c = state.split(self.rnn_layers, dim=0)
            y, (h, c) = self.rnn(x.unsqueeze(0), (h.contiguous(), c.contiguous()))
            state = torch.cat([h, c], dim=0)
        return y.squeeze(0), state

    def _head(self, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        y = self.norm(y)
        return self.mlp(torch.cat([y, x], dim=-1) if self.concat_input else y)

    def step(self, obs: dict[str, torch.Tensor], state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs: dict of (B, ...), state (S, B, H) -> features (B, out_dim), new state."""
        x = self.encoder(obs)
        y, state = self._rnn_step(x, state)
        return self._head(y, x), state

    def sequence(self, obs_seq: dict[str, torch.Tensor], state0: torch.Tensor, episode_starts: torch.Tensor,
                 return_input: bool = False):
        """obs_seq: dict of (T, B, ...), state0 (S, B, H), episode_starts (T, B) bool -> features (T, B, out_dim), and
        with return_input the encoder's output (T, B, F) too.

        The state is zeroed before every step t where episode_starts[t] (obs_seq[t] is a new episode's first obs), so a
        sequence may span episode boundaries. Step by step, since a reset can fall on any step of any row.
        """
        T, B = episode_starts.shape
        flat = {k: v.reshape(T * B, *v.shape[2:]) for k, v in obs_seq.items()}  # (T*B, ...): encoder sees a batch
        x = self.encoder(flat).reshape(T, B, -1)  # (T, B, F)
        if self.segments:
            ys = self._rnn_segments(x, state0, episode_starts)
        else:
            state, ys = state0, []
            for t in range(T):
                state = reset_hidden(state, episode_starts[t])
                y, state = self._rnn_step(x[t], state)
                ys.append(y)
            ys = torch.stack(ys)
        features = self._head(ys, x)  # (T, B, out_dim)
        return (features, x) if return_input else features

    def _rnn_segments(self, x: torch.Tensor, state0: torch.Tensor, episode_starts: torch.Tensor) -> torch.Tensor:
        """The step loop's RNN outputs (T, B, H) from one RNN call: every row is cut at its episode starts into
        segments, each segment becomes a row of its own, left-aligned and zero-padded to T (the padding comes after
        the segment, so it cannot change its outputs), starting from the row's state (the first segment, unless it
        begins an episode) or from zeros. One host sync: the number of segments."""
        T, B, F = x.shape
        begin = episode_starts.clone()
        begin[0] = True
        flat_begin = begin.t().reshape(-1)  # (B*T,) in (row, step) order
        seg = flat_begin.long().cumsum(0) - 1  # segment of every (row, step)
        num_seg = int(seg[-1].item()) + 1
        step = torch.arange(T, device=x.device).repeat(B)
        pos = step - step[flat_begin][seg]  # position of (row, step) in its segment
        x_seg = x.new_zeros(T, num_seg, F).index_put((pos, seg), x.transpose(0, 1).reshape(B * T, F))
        first = seg.view(B, T)[:, 0]  # each row's first segment
        kept = reset_hidden(state0, episode_starts[0])
        state = state0.new_zeros(state0.shape[0], num_seg, state0.shape[2]).index_copy(1, first, kept)
        if self.rnn_type == "gru":
            y_seg, _ = self.rnn(x_seg, state.contiguous())
        else:
            h, c = state.split(self.rnn_layers, dim=0)
            y_seg, _ = self.rnn(x_seg, (h.contiguous(), c.contiguous()))
        return y_seg[pos, seg].view(B, T, -1).transpose(0, 1)


class PolicyEval(NamedTuple):
    log_prob: torch.Tensor  # (T, B) log pi(a | history), summed over action dims
    entropy: torch.Tensor  # (T, B) Gaussian entropy, summed over action dims
    value: torch.Tensor  # (T, B) in (scaled) reward units, already denormalised
    action_mean: torch.Tensor  # (T, B, A) for the bounds loss


_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def gaussian_log_prob(actions: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(actions; mean, diag(exp(log_std))^2), summed over the last (action) dim: (..., A) -> (...)."""
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std - _HALF_LOG_2PI).sum(-1)


class ActorCritic(nn.Module):
    """Recurrent Gaussian actor and (optionally asymmetric) recurrent critic, each with its own trunk.

    obs_dims: {obs name: vector size} from env.obs_dims. actor_encoder / critic_encoder: optional modules replacing the
    default ConcatEncoder (the student's depth CNN goes here); normalized_keys: which obs get a RunningMeanStd
    (default: every key the default encoders read). Hidden state is explicit: see the module docstring.
    """

    def __init__(self, obs_dims: dict[str, int], num_actions: int, cfg: ActorCriticCfg | None = None,
                 actor_encoder: nn.Module | None = None, critic_encoder: nn.Module | None = None,
                 normalized_keys: tuple[str, ...] | None = None):
        super().__init__()
        cfg = cfg or ActorCriticCfg()
        self.cfg = cfg
        # vector obs have an int size; image obs (the student's depth) a shape tuple
        self.obs_dims = {k: int(v) if isinstance(v, int) else tuple(int(x) for x in v) for k, v in obs_dims.items()}
        self.num_actions = int(num_actions)
        self.actor_keys = ("policy",)
        self.critic_keys = ("critic",) if cfg.asymmetric_critic else ("policy",)
        if normalized_keys is None:
            normalized_keys = tuple(dict.fromkeys(self.actor_keys + self.critic_keys))
        normalized_keys = normalized_keys if cfg.normalize_obs else ()
        self.obs_normalizers = nn.ModuleDict({k: RunningMeanStd(self.obs_dims[k], clip=cfg.obs_clip)
                                              for k in normalized_keys})

        actor_encoder = actor_encoder or ConcatEncoder(self.actor_keys, self.obs_dims)
        critic_encoder = critic_encoder or ConcatEncoder(self.critic_keys, self.obs_dims)
        self.actor = RecurrentTrunk(actor_encoder, cfg.rnn_type, cfg.rnn_hidden, cfg.rnn_layers, cfg.rnn_layer_norm,
                                    cfg.rnn_concat_input, cfg.mlp_hidden, cfg.activation)
        self.critic = RecurrentTrunk(critic_encoder, cfg.rnn_type, cfg.critic_rnn_hidden, cfg.rnn_layers,
                                     cfg.rnn_layer_norm, cfg.rnn_concat_input, cfg.critic_mlp_hidden, cfg.activation)
        self.actor.segments = self.critic.segments = cfg.rnn_segments
        self.action_mean = nn.Linear(self.actor.out_dim, self.num_actions)
        nn.init.orthogonal_(self.action_mean.weight, 0.01)  # near-zero initial means: start from the neutral pose
        nn.init.zeros_(self.action_mean.bias)
        self.log_std = nn.Parameter(torch.full((self.num_actions,), float(cfg.init_log_std)))
        self.value_head = nn.Linear(self.critic.out_dim, 1)
        nn.init.orthogonal_(self.value_head.weight, 1.0)
        nn.init.zeros_(self.value_head.bias)
        self.value_normalizer = RunningMeanStd((1,), clip=None) if cfg.normalize_value else None

    # -- model description, so a checkpoint alone can rebuild the network (evaluation, distillation) --
    def describe(self) -> dict:
        return {"obs_dims": dict(self.obs_dims), "num_actions": self.num_actions, "cfg": dataclasses.asdict(self.cfg)}

    @classmethod
    def from_description(cls, desc: dict) -> "ActorCritic":
        return cls(desc["obs_dims"], desc["num_actions"], dataclass_from_dict(ActorCriticCfg, desc["cfg"]))

    # -- hidden state --
    def initial_hidden(self, batch_size: int, device: torch.device | str | None = None) -> dict[str, torch.Tensor]:
        return {"actor": self.actor.initial_state(batch_size, device),
                "critic": self.critic.initial_state(batch_size, device)}

    reset_hidden = staticmethod(reset_hidden)  # so callers holding only the agent can reset

    # -- normalisation --
    def normalize_obs(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: (self.obs_normalizers[k](v) if k in self.obs_normalizers else v) for k, v in obs.items()}

    @torch.no_grad()
    def update_obs_normalizers(self, obs: dict[str, torch.Tensor]) -> None:
        """obs: dict of (..., dim) batches, e.g. a whole rollout (T, N, dim)."""
        for k, rms in self.obs_normalizers.items():
            rms.update(obs[k])

    def _denormalize_value(self, v: torch.Tensor) -> torch.Tensor:
        return self.value_normalizer.denormalize(v) if self.value_normalizer is not None else v

    def normalize_value(self, v: torch.Tensor) -> torch.Tensor:
        """Reward units -> the value head's output units (identity without value normalisation)."""
        if self.value_normalizer is None:
            return v
        vn = self.value_normalizer
        return (v - vn.mean.to(v.dtype)) / torch.sqrt(vn.var.to(v.dtype) + vn.epsilon)

    def _log_std(self) -> torch.Tensor:
        return self.log_std.clamp(self.cfg.log_std_min, self.cfg.log_std_max)

    # -- acting (one step, rollout) --
    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor], hidden: dict[str, torch.Tensor]):
        """One step for B worlds. hidden must already be reset for worlds starting an episode (reset_hidden).

        Returns (action (B, A) unclipped sample, log_prob (B,), value (B,) in reward units, new_hidden).
        """
        obs = self.normalize_obs(obs)
        feat, h_actor = self.actor.step(obs, hidden["actor"])
        mean = self.action_mean(feat)
        log_std = self._log_std()
        action = mean + torch.exp(log_std) * torch.randn_like(mean)
        log_prob = gaussian_log_prob(action, mean, log_std)
        cfeat, h_critic = self.critic.step(obs, hidden["critic"])
        value = self._denormalize_value(self.value_head(cfeat)).squeeze(-1)
        return action, log_prob, value, {"actor": h_actor, "critic": h_critic}

    @torch.no_grad()
    def act_deterministic(self, obs: dict[str, torch.Tensor], hidden: dict[str, torch.Tensor]):
        """Action means for evaluation / export; runs only the actor. Returns (action_mean (B, A), new_hidden)."""
        feat, h_actor = self.actor.step(self.normalize_obs(obs), hidden["actor"])
        return self.action_mean(feat), {**hidden, "actor": h_actor}

    @torch.no_grad()
    def value(self, obs: dict[str, torch.Tensor], hidden: dict[str, torch.Tensor]):
        """Critic only, for the bootstrap value after the last rollout step. Returns (value (B,), new_hidden).
        The caller decides whether to keep new_hidden (the rollout does not: see rsl_rl PR #206)."""
        cfeat, h_critic = self.critic.step(self.normalize_obs(obs), hidden["critic"])
        return self._denormalize_value(self.value_head(cfeat)).squeeze(-1), {**hidden, "critic": h_critic}

    # -- evaluating stored sequences (PPO update, with gradients) --
    def evaluate(self, obs_seq: dict[str, torch.Tensor], hidden0: dict[str, torch.Tensor], done_seq: torch.Tensor,
                 actions: torch.Tensor) -> PolicyEval:
        """Re-run T steps of B sequences with gradients (truncated BPTT over T).

        obs_seq: dict of (T, B, dim); hidden0: the state each sequence started from (as act() received it);
        done_seq (T, B) bool: True where obs_seq[t] is the first obs of a new episode (the env's `done` of step t-1),
        so the state is zeroed there; actions (T, B, A) as sampled. Returns PolicyEval(log_prob, entropy, value,
        action_mean), unpackable as a tuple.
        """
        obs_seq = self.normalize_obs(obs_seq)
        feat = self.actor.sequence(obs_seq, hidden0["actor"], done_seq)
        mean = self.action_mean(feat)  # (T, B, A)
        log_std = self._log_std()
        log_prob = gaussian_log_prob(actions, mean, log_std)
        entropy = (log_std + 0.5 + _HALF_LOG_2PI).sum(-1).expand(log_prob.shape)  # state-independent sigma
        cfeat = self.critic.sequence(obs_seq, hidden0["critic"], done_seq)
        value = self._denormalize_value(self.value_head(cfeat)).squeeze(-1)
        return PolicyEval(log_prob, entropy, value, mean)


# ----------------------------------------------------------------------------------------------------------------------
# 4b. The depth student: CNN over one depth image + proprioception -> the same GRU trunk -> the same action head


@dataclass
class StudentNetCfg:
    cnn_channels: tuple[int, ...] = (16, 32, 64, 64)  # conv widths, 3x3 stride 2 (the first 5x5): 64 px -> 4 px
    cnn_features: int = 128  # linear layer after the convolutions; Isaac Lab dexsuite CNN ends at 128 too
    # "conv": the strided stack above, flattened. "spatial_softmax": keypoints (Levine et al. 2016, "End-to-end
    # training of deep visuomotor policies"): a softmax over each of the last conv layer's maps, kept at 1/4 of the
    # image, gives that map's expected pixel (x, y), the nearness there and that point in metres: a position read
    # out, rather than left for the flattened strided stack to carry (on the CPU per-frame probe it beat the strided
    # stack in 14% fewer steps; no student has been trained with it yet: docs/benchmarks.md, "Keypoints in metres")
    encoder: str = "conv"
    keypoints: int = 32  # spatial_softmax: maps of the last conv layer, each one keypoint
    rnn_type: str = "gru"  # "gru" | "lstm", as the teacher
    rnn_hidden: int = 256  # units; as the teacher (LEAP_Hand_Sim GRU 256)
    rnn_layers: int = 1
    mlp_hidden: tuple[int, ...] = (256, 128)  # units after the GRU
    activation: str = "elu"
    depth_near: float = 0.1  # m: depth is mapped to [0, 1] over [near, far] (= CatchEnvCfg.depth_near/far)
    depth_far: float = 3.0  # m
    depth_fov_deg: float = 100.0  # deg, the camera's vertical field of view (= CatchEnvCfg.depth_fov_deg): keypoints are
    #                               back-projected through it
    # what the encoder reads: "nearness" = (far - depth) / (far - near), 0 where nothing is in range and 1 at near, or
    # "depth" = (depth - near) / (far - near), 1 where nothing is. On a 64x64 toy image neither encoder learnt where a
    # one-pixel object was from "depth" in 400 Adam steps, and both did from "nearness" (docs/benchmarks.md,
    # "The object is in the frames"): an empty image should be zeros, so only things in range excite the filters
    depth_input: str = "nearness"
    aux_dim: int = 3  # auxiliary head: the object's position relative to the palm, m (DextrAH-style aux loss)
    # a second head, linear on the image features alone (no proprio, no memory), for StudentCfg.image_aux_coef: the
    # aux head above reads the GRU, which on the CPU probe learnt the object from the proprio and time as well as it
    # did from the images (docs/benchmarks.md, "The aux head's truth, as old as its frames"); this one can only be
    # right by reading the frame
    image_aux: bool = False
    # units of the image head's one hidden layer (the activation above); 0: linear, as the head was first probed
    image_aux_hidden: int = 0
    init_log_std: float = -1.0  # log sigma of the exploration noise used when acting stochastically
    # what a saved net that lacks a field used (dataclass_from_dict fills them in): students saved before 2026-12-18
    # read depth
    PREDATED: typing.ClassVar[dict] = {"depth_input": "depth"}


class DepthProprioEncoder(nn.Module):
    """Encoder contract of ConcatEncoder: forward(obs dict of (M, ...)) -> (M, out_dim). Reads obs["depth"]
    (M, 1, H, W) in m and obs["proprio"] (M, P), already normalised."""

    def __init__(self, depth_shape: tuple[int, int, int], proprio_dim: int, cfg: StudentNetCfg):
        super().__init__()
        if cfg.encoder not in ("conv", "spatial_softmax"):
            raise ValueError(f"StudentNetCfg.encoder must be 'conv' or 'spatial_softmax', got {cfg.encoder!r}")
        if cfg.depth_input not in ("nearness", "depth"):
            raise ValueError(f"StudentNetCfg.depth_input must be 'nearness' or 'depth', got {cfg.depth_input!r}")
        self.nearness = cfg.depth_input == "nearness"
        act = _ACTIVATIONS[cfg.activation]
        self.spatial_softmax = cfg.encoder == "spatial_softmax"
        if self.spatial_softmax:  # two stride-2 layers (1/4 of the image), then stride 1 to the keypoint maps
            widths, strides = tuple(cfg.cnn_channels[:3]) + (int(cfg.keypoints),), (2, 2, 1, 1)
        else:
            widths, strides = tuple(cfg.cnn_channels), (2,) * len(cfg.cnn_channels)
        layers, c_in = [], depth_shape[0]
        for k, (c_out, stride) in enumerate(zip(widths, strides)):
            layers.append(nn.Conv2d(c_in, c_out, 5 if k == 0 else 3, stride=stride, padding=2 if k == 0 else 1))
            if not (self.spatial_softmax and k == len(widths) - 1):  # keypoint maps are logits: no activation
                layers.append(act())
            c_in = c_out
        self.cnn = nn.Sequential(*layers) if self.spatial_softmax else nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            cnn_out_shape = self.cnn(torch.zeros(1, *depth_shape)).shape
        if self.spatial_softmax:
            _, _, map_h, map_w = cnn_out_shape
            ys, xs = torch.meshgrid(torch.linspace(-1, 1, map_h), torch.linspace(-1, 1, map_w), indexing="ij")
            self.register_buffer("pixel_xy", torch.stack([xs.flatten(), ys.flatten()], dim=-1), persistent=False)
            # the depth read at a keypoint is the nearest return of its map cell (a max-pool of nearness): an average
            # would blend a 1-2 pixel object, which is what a throw is at 64x64 beyond ~1 m, into the background
            img_h, img_w = depth_shape[1:]
            self.nearest_pool = (nn.MaxPool2d((img_h // map_h, img_w // map_w))
                                 if img_h % map_h == 0 and img_w % map_w == 0 else nn.AdaptiveMaxPool2d((map_h, map_w)))
            self.log_temperature = nn.Parameter(torch.zeros(()))  # learned softmax sharpness
            # a map cell's centre, in units of the image's half width and height (pixel_xy runs -1..1 over centres)
            tan_up = math.tan(math.radians(cfg.depth_fov_deg) / 2)
            self.register_buffer("ray_xy", torch.tensor([tan_up * img_w / img_h * (map_w - 1) / map_w,
                                                         -tan_up * (map_h - 1) / map_h]), persistent=False)
            flat = 6 * int(cfg.keypoints)  # (x, y, image value) and the point in the camera frame per keypoint
        else:
            flat = cnn_out_shape[-1]
        self.cnn_out = nn.Sequential(nn.Linear(flat, cfg.cnn_features), act())
        self.near, self.far = float(cfg.depth_near), float(cfg.depth_far)
        self.out_dim = cfg.cnn_features + int(proprio_dim)

    def keypoints(self, image: torch.Tensor) -> torch.Tensor:
        """(M, 1, H, W) image in [0, 1] (nearness or depth, as cfg.depth_input) -> (M, K, 6): each map's expected
        (x, y) in [-1, 1], the image's value there (the nearest return of each map cell), and that point in the
        camera frame (right, up, ahead; m)."""
        logits = self.cnn(image).flatten(2) * self.log_temperature.exp()  # (M, K, HW)
        attention = torch.softmax(logits, dim=-1)
        xy = attention @ self.pixel_xy  # (M, K, 2)
        nearest = self.nearest_pool(image) if self.nearness else -self.nearest_pool(-image)
        value_at = attention @ nearest.flatten(2).transpose(1, 2)  # (M, K, 1)
        # the camera is fixed, so hand the net the 3-D point rather than have it learn the product of pixel and depth:
        # on the per-frame probe that cut the error on seen frames at 1.5-2.5 m by 29-40% (docs/benchmarks.md)
        ahead_m = self.near + (self.far - self.near) * (1.0 - value_at if self.nearness else value_at)
        point = torch.cat([xy * self.ray_xy * ahead_m, ahead_m], dim=-1)
        return torch.cat([xy, value_at, point], dim=-1)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        depth01 = (obs["depth"] - self.near) / (self.far - self.near)  # (M, 1, H, W) in [0, 1]
        image = 1.0 - depth01 if self.nearness else depth01
        image = self.keypoints(image).flatten(1) if self.spatial_softmax else self.cnn(image)
        return torch.cat([self.cnn_out(image), obs["proprio"]], dim=-1)


class StudentPolicy(nn.Module):
    """Depth + proprioception -> GRU -> Gaussian action head (as the teacher's) and an auxiliary object-position
    head. Hidden state explicit, (S, B, H) as RecurrentTrunk. obs_dims needs "depth" (1, H, W) and "proprio" P."""

    def __init__(self, obs_dims: dict, num_actions: int, cfg: StudentNetCfg | None = None):
        super().__init__()
        cfg = cfg or StudentNetCfg()
        self.cfg = cfg
        self.obs_dims = {"depth": tuple(int(x) for x in obs_dims["depth"]), "proprio": int(obs_dims["proprio"])}
        self.num_actions = int(num_actions)
        self.proprio_normalizer = RunningMeanStd(self.obs_dims["proprio"])
        encoder = DepthProprioEncoder(self.obs_dims["depth"], self.obs_dims["proprio"], cfg)
        self.trunk = RecurrentTrunk(encoder, cfg.rnn_type, cfg.rnn_hidden, cfg.rnn_layers, True, True,
                                    cfg.mlp_hidden, cfg.activation)
        self.action_mean = nn.Linear(self.trunk.out_dim, self.num_actions)
        nn.init.orthogonal_(self.action_mean.weight, 0.01)
        nn.init.zeros_(self.action_mean.bias)
        self.log_std = nn.Parameter(torch.full((self.num_actions,), float(cfg.init_log_std)))
        self.aux_head = nn.Linear(self.trunk.out_dim, cfg.aux_dim)
        self.image_aux_head = None
        if cfg.image_aux_hidden < 0:
            raise ValueError("StudentNetCfg.image_aux_hidden is a layer width (0: linear head), "
                             f"got {cfg.image_aux_hidden}")
        # PyTorch's default init, not _mlp's orthogonal one: the CPU probe measured this head with the default
        if cfg.image_aux and cfg.image_aux_hidden > 0:
            self.image_aux_head = nn.Sequential(nn.Linear(cfg.cnn_features, cfg.image_aux_hidden),
                                                _ACTIVATIONS[cfg.activation](), nn.Linear(cfg.image_aux_hidden, 3))
        elif cfg.image_aux:
            self.image_aux_head = nn.Linear(cfg.cnn_features, 3)

    def describe(self) -> dict:
        return {"obs_dims": {"depth": list(self.obs_dims["depth"]), "proprio": self.obs_dims["proprio"]},
                "num_actions": self.num_actions, "cfg": dataclasses.asdict(self.cfg)}

    @classmethod
    def from_description(cls, desc: dict) -> "StudentPolicy":
        return cls(desc["obs_dims"], desc["num_actions"], dataclass_from_dict(StudentNetCfg, desc["cfg"]))

    def initial_hidden(self, batch_size: int, device: torch.device | str | None = None) -> torch.Tensor:
        return self.trunk.initial_state(batch_size, device)

    def _inputs(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {"depth": obs["depth"], "proprio": self.proprio_normalizer(obs["proprio"])}

    def step(self, obs: dict[str, torch.Tensor], hidden: torch.Tensor):
        """One step for B worlds -> (action_mean (B, A), aux (B, aux_dim), new hidden). hidden reset by the caller."""
        feat, hidden = self.trunk.step(self._inputs(obs), hidden)
        return self.action_mean(feat), self.aux_head(feat), hidden

    def sequence(self, obs_seq: dict[str, torch.Tensor], hidden0: torch.Tensor, episode_starts: torch.Tensor,
                 image_aux: bool = False):
        """(T, B, ...) sequences with gradients (truncated BPTT) -> (action_mean (T, B, A), aux (T, B, aux_dim)), and
        with image_aux the image head's estimate (T, B, 3) too: the object's position (m, robot base frame) when
        each frame was taken, from that frame alone."""
        feat, encoded = self.trunk.sequence(self._inputs(obs_seq), hidden0, episode_starts, return_input=True)
        if not image_aux:
            return self.action_mean(feat), self.aux_head(feat)
        if self.image_aux_head is None:
            raise ValueError("this student has no image head: build it with StudentNetCfg(image_aux=True)")
        # the encoder's output is [image features, proprio]: the head sees the first part only
        return self.action_mean(feat), self.aux_head(feat), self.image_aux_head(encoded[..., :self.cfg.cnn_features])


class PolicyStep(nn.Module):
    """One policy step as a plain function of tensors, for ONNX export: (inputs..., hidden) -> (action, hidden).
    Wraps a StudentPolicy (inputs depth, proprio) or a teacher ActorCritic (input policy)."""

    def __init__(self, policy: nn.Module):
        super().__init__()
        self.policy = policy
        self.is_student = isinstance(policy, StudentPolicy)

    def forward(self, *args):
        if self.is_student:
            depth, proprio, hidden = args
            action, _, hidden = self.policy.step({"depth": depth, "proprio": proprio}, hidden)
        else:
            obs, hidden = args
            action, h = self.policy.act_deterministic({"policy": obs}, {"actor": hidden, "critic": hidden[:0]})
            hidden = h["actor"]
        return action.clamp(-1.0, 1.0), hidden


# ----------------------------------------------------------------------------------------------------------------------
# 5. Checkpoints: plain data only, written atomically, read with weights_only


class CheckpointError(ValueError):
    """A checkpoint could not be used; the message names the path and what is wrong."""


_PLAIN_SCALARS = (bool, int, float, str, type(None))


def _check_plain(obj: Any, where: str) -> None:
    if isinstance(obj, torch.Tensor) or isinstance(obj, _PLAIN_SCALARS):
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, (str, int)):
                raise TypeError(f"checkpoint payload{where}: key {k!r} is a {type(k).__name__}, not str/int")
            _check_plain(v, f"{where}[{k!r}]")
        return
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _check_plain(v, f"{where}[{i}]")
        return
    raise TypeError(f"checkpoint payload{where} is a {type(obj).__module__}.{type(obj).__qualname__}; checkpoints hold "
                    "only tensors, numbers, strings, None, lists/tuples and dicts (so weights_only loading works)")


RUN_CHECKPOINT = "checkpoint.pt"  # a run folder's own checkpoint, rewritten as the run goes


def warn_if_budget_spent(wall_before_s: float, budget_s: float, max_minutes: float | None) -> None:
    """A resume whose run has used up --max-minutes (the budget counts the whole run) trains nothing: say so, on rank
    0, rather than end without a word."""
    if is_main() and wall_before_s >= budget_s:
        print(f"WARNING: this run has already used {wall_before_s / 60:.1f} min of --max-minutes {max_minutes:g} "
              "(the budget counts the whole run, resumes included): nothing to train; raise --max-minutes",
              file=sys.stderr)


def run_dir_for(resume: str | None, log_dir: str, name: str, prefix: str) -> str:
    """Where a run writes. A fresh run: log_dir/name (else prefix_<time>). A resume of a run folder's checkpoint.pt:
    that folder, whose log and curves go on. A resume of any other file (a committed or copied checkpoint such as
    checkpoints/teacher.pt): a new log_dir/prefix_<time>, so the file and its folder are left as they are; not
    log_dir/name, since a resume's name is the saved run's and that folder may hold another run."""
    if resume is not None and os.path.basename(resume) == RUN_CHECKPOINT:
        return os.path.dirname(os.path.abspath(resume))
    stamp = time.strftime(f"{prefix}_%Y%m%d-%H%M%S")
    run_dir = broadcast_object(os.path.join(log_dir, stamp if resume is not None or not name else name))  # rank 0's
    if resume is not None and is_main():
        print(f"note: {resume} is not a run folder's {RUN_CHECKPOINT}: the resumed run writes to {run_dir} (its log "
              "and curves start there; the counters and curricula continue)", file=sys.stderr)
    return run_dir


def save_checkpoint(path: str | os.PathLike, payload: dict) -> None:
    """Write payload to path atomically: a temp file in the same directory, fsync, then os.replace.

    A crash or Ctrl-C mid-write leaves the previous checkpoint intact. The payload is checked for plain types first,
    so a checkpoint that would not load under weights_only=True is never written.
    """
    path = os.fspath(path)
    _check_plain(payload, "")
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    try:  # make the rename itself durable
        dir_fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass  # some filesystems refuse fsync on a directory; the file itself is already on disk


def load_checkpoint(path: str | os.PathLike, device: torch.device | str = "cpu",
                    required_keys: tuple[str, ...] = ()) -> dict:
    """Load a checkpoint dict with torch.load(weights_only=True); any failure is one CheckpointError naming the path."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        what = "is a directory, not a checkpoint file" if os.path.isdir(path) else "does not exist"
        raise CheckpointError(f"checkpoint {path!r} {what}")
    try:
        payload = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as e:
        # weights_only refusals arrive as UnpicklingError with a long advice text; keep the line that names the culprit
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        culprit = next((ln for ln in lines if "Unsupported" in ln or "GLOBAL" in ln), lines[0] if lines else "")
        if "weights_only" in str(e) or "Unsupported" in str(e):
            raise CheckpointError(f"checkpoint {path!r} contains a pickled Python object, refused by "
                                  f"torch.load(weights_only=True): {culprit}") from None
        raise CheckpointError(f"checkpoint {path!r} is not a torch checkpoint or is corrupt: {culprit}") from None
    except Exception as e:  # zip reader RuntimeError, EOFError, OSError ...: torch's message is deep and unhelpful
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"checkpoint {path!r} is not a torch checkpoint or is corrupt "
                              f"({type(e).__name__}: {first})") from None
    if not isinstance(payload, dict):
        raise CheckpointError(f"checkpoint {path!r} holds a {type(payload).__name__}, expected a dict")
    missing = [k for k in required_keys if k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint {path!r} lacks keys {missing} (has {sorted(payload)})")
    return payload


def load_state_checked(target: nn.Module | torch.optim.Optimizer, state: dict, path: str, what: str) -> None:
    """load_state_dict with the mismatch reported as a CheckpointError (path, what, missing/unexpected/shape)."""
    if isinstance(target, nn.Module):
        expected = target.state_dict()
        missing = [k for k in expected if k not in state]
        unexpected = [k for k in state if k not in expected]
        shapes = [f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(v.shape)}"
                  for k, v in expected.items() if k in state and isinstance(state[k], torch.Tensor)
                  and tuple(state[k].shape) != tuple(v.shape)]
        if missing or unexpected or shapes:
            parts = []
            if shapes:
                parts.append(f"incompatible shapes {shapes[:5]}" + (" ..." if len(shapes) > 5 else ""))
            if missing:
                parts.append(f"missing {missing[:5]}" + (" ..." if len(missing) > 5 else ""))
            if unexpected:
                parts.append(f"unexpected {unexpected[:5]}" + (" ..." if len(unexpected) > 5 else ""))
            raise CheckpointError(f"checkpoint {path!r}: '{what}' does not fit this model: " + "; ".join(parts) +
                                  " (was it trained with other network sizes or observation dims?)")
        target.load_state_dict(state)
        return
    try:
        target.load_state_dict(state)
    except (ValueError, KeyError, RuntimeError) as e:
        raise CheckpointError(f"checkpoint {path!r}: '{what}' does not fit: {e}") from None


def capture_rng_state() -> dict:
    """Every RNG the training touches, as plain tensors/numbers (checkpoint-safe under weights_only)."""
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    return {
        "torch_cpu": torch.get_rng_state(),
        "torch_cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": {"name": np_name, "keys": torch.from_numpy(np_keys.astype(np.int64)), "pos": int(np_pos),
                  "has_gauss": int(np_has_gauss), "cached_gaussian": float(np_gauss)},
        "python": {"version": py_version, "state": torch.tensor(py_state, dtype=torch.int64), "gauss_next": py_gauss},
    }


def restore_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch_cpu"].cpu())
    cuda_states = [s.cpu() for s in state.get("torch_cuda", [])]
    if cuda_states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(cuda_states[:torch.cuda.device_count()])
    npst = state["numpy"]
    np.random.set_state((npst["name"], npst["keys"].cpu().numpy().astype(np.uint32), npst["pos"], npst["has_gauss"],
                         npst["cached_gaussian"]))
    py = state["python"]
    random.setstate((py["version"], tuple(int(x) for x in py["state"].tolist()), py["gauss_next"]))


TEACHER_FORMAT = "catch-teacher-v1"  # train_teacher.py checkpoints
STUDENT_FORMAT = "catch-student-v1"  # train_student.py checkpoints


def load_policy(path: str | os.PathLike, device: torch.device | str, kind: str) -> tuple[nn.Module, dict]:
    """A teacher (ActorCritic) or student (StudentPolicy) rebuilt from its checkpoint, on `device`, and the payload.
    kind: "teacher" | "student". Raises one CheckpointError naming the path and what is wrong."""
    fmt, weights, cls = {"teacher": (TEACHER_FORMAT, "agent", ActorCritic),
                         "student": (STUDENT_FORMAT, "student", StudentPolicy)}[kind]
    payload = load_checkpoint(path, device, ("format",))
    if payload["format"] != fmt:
        other = "student" if kind == "teacher" else "teacher"
        raise CheckpointError(f"checkpoint {str(path)!r} has format {payload['format']!r}, expected {fmt!r} "
                              f"(a {kind} checkpoint; is this a {other}'s?)")
    missing = [k for k in (weights, "model") if k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} lacks keys {missing} (has {sorted(payload)})")
    try:
        policy = cls.from_description(payload["model"])
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"checkpoint {str(path)!r}: its 'model' description does not build a {cls.__name__}: "
                              f"{type(e).__name__}: {e}") from None
    load_state_checked(policy, payload[weights], str(path), kind)
    return policy.to(device), payload


# ----------------------------------------------------------------------------------------------------------------------
# 6. Command line from a dataclass (argparse only: the GPU machine has no tyro)


def _field_comments(cls) -> dict[str, str]:
    """field name -> help text: the field's trailing `# comment`, else the comment lines right above it."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    comments: dict[int, str] = {}  # 1-based line -> comment text
    code_lines: set[int] = set()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
        elif tok.type not in (tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER):
            code_lines.update(range(tok.start[0], tok.end[0] + 1))
    class_node = ast.parse(source).body[0]
    out = {}
    for node in class_node.body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            trailing = [comments[ln] for ln in range(node.lineno, node.end_lineno + 1) if ln in comments]
            if not trailing:
                ln = node.lineno - 1
                while ln in comments and ln not in code_lines:
                    trailing.insert(0, comments[ln])
                    ln -= 1
            if trailing:
                out[node.target.id] = " ".join(trailing)
    return out


def _unwrap_optional(tp) -> tuple[Any, bool]:
    args = typing.get_args(tp)
    if (typing.get_origin(tp) in (typing.Union, types.UnionType)) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return rest[0], True
    return tp, False


def _scalar_parser(tp, optional: bool, name: str):
    if tp not in (int, float, str):
        raise TypeError(f"config_from_args: field {name!r} has unsupported type {tp!r}")

    def parse(text: str):
        if optional and text.lower() == "none":
            return None
        return tp(text)
    parse.__name__ = tp.__name__ + ("|None" if optional else "")
    return parse


def _add_dataclass_args(parser: argparse.ArgumentParser, cls, defaults, prefix: str, dests: dict) -> None:
    hints = typing.get_type_hints(cls)
    comments = _field_comments(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, optional = _unwrap_optional(hints[f.name])
        default = getattr(defaults, f.name)
        if dataclasses.is_dataclass(tp):
            _add_dataclass_args(parser, tp, default, f"{prefix}{f.name}.", dests)
            continue
        flag = "--" + prefix + f.name.replace("_", "-")
        dest = (prefix + f.name).replace(".", "__")
        dests[dest] = (prefix + f.name)
        text = f.metadata.get("help") or comments.get(f.name, "")
        help_text = f"{text} (default: {default!r})".replace("%", "%%")
        if tp is bool:
            parser.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, default=default, help=help_text)
        elif typing.get_origin(tp) is tuple:
            elem = typing.get_args(tp)[0]
            parser.add_argument(flag, dest=dest, nargs="+", type=_scalar_parser(elem, False, f.name),
                                default=default, metavar=elem.__name__.upper(), help=help_text)
        else:
            parser.add_argument(flag, dest=dest, type=_scalar_parser(tp, optional, f.name), default=default,
                                metavar=tp.__name__.upper(), help=help_text)


def config_from_args(cls, argv: list[str] | None = None, defaults=None, description: str | None = None):
    """Build cls from a command line: field `num_envs` -> `--num-envs N`, bool -> `--flag/--no-flag`,
    tuple[int, ...] -> `--sizes 512 256`, `X | None` accepts `none`, nested dataclass field `model` -> `--model.x`.
    Help comes from field metadata {"help": ...} or the field's comment. Unknown arguments are an error.
    defaults: an instance of cls whose values replace the declared defaults (e.g. a resumed run's saved config).
    """
    defaults = defaults if defaults is not None else cls()
    parser = argparse.ArgumentParser(description=description)
    dests: dict[str, str] = {}
    _add_dataclass_args(parser, cls, defaults, "", dests)
    ns = vars(parser.parse_args(sys.argv[1:] if argv is None else argv))  # parse_args exits on unknown flags
    flat = {dotted: ns[dest] for dest, dotted in dests.items()}
    return _build_from_flat(cls, flat, "")


def _build_from_flat(cls, flat: dict, prefix: str):
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, _ = _unwrap_optional(hints[f.name])
        if dataclasses.is_dataclass(tp):
            kwargs[f.name] = _build_from_flat(tp, flat, f"{prefix}{f.name}.")
        else:
            value = flat[prefix + f.name]
            kwargs[f.name] = tuple(value) if isinstance(value, list) else value
    return cls(**kwargs)


def dataclass_from_dict(cls, d: dict):
    """Inverse of dataclasses.asdict for configs read back from a checkpoint: nested dataclasses rebuilt, lists ->
    tuples; keys missing from d keep their defaults (older checkpoint), or the value cls.PREDATED gives for a field that
    changed its default; unknown keys are an error."""
    d = {**getattr(cls, "PREDATED", {}), **d}
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{cls.__name__} has no fields {unknown}")
    kwargs = {}
    for name, value in d.items():
        tp, _ = _unwrap_optional(hints[name])
        if dataclasses.is_dataclass(tp) and isinstance(value, dict):
            value = dataclass_from_dict(tp, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


# ----------------------------------------------------------------------------------------------------------------------
# 7. Distributed helpers (torchrun --nproc_per_node=N): one process per device, gradients averaged by all-reduce.
# Every helper is a no-op when torch.distributed is not initialised, so single-process runs are unchanged.


def shutdown_distributed() -> None:
    """End the torchrun process group, if init_distributed() started one."""
    import torch.distributed as dist
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def init_distributed() -> tuple[int, int, int, str]:
    """-> (rank, world_size, local_rank, device). Initialises the process group only when WORLD_SIZE > 1 (nccl on
    CUDA, gloo on the CPU); device is cuda:LOCAL_RANK when CUDA is available, else "cpu". NCCL_NVLS_ENABLE is left
    as the environment sets it."""
    import torch.distributed as dist
    ws = int(os.environ.get("WORLD_SIZE", "1"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu"
    if ws > 1 and not dist.is_initialized():
        if device.startswith("cuda"):
            torch.cuda.set_device(local_rank)
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return rank(), world_size(), local_rank, device


def world_size() -> int:
    import torch.distributed as dist
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def rank() -> int:
    import torch.distributed as dist
    return dist.get_rank() if dist.is_available() and dist.is_initialized() else 0


def is_main() -> bool:
    """Rank 0 (or the only process): the one that logs, checkpoints and benchmarks."""
    return rank() == 0


def all_reduce_sum_(t: torch.Tensor) -> torch.Tensor:
    """In place: the sum over ranks (identity in a single process). Returns t."""
    if world_size() > 1:
        import torch.distributed as dist
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t


def all_reduce_mean_(t: torch.Tensor) -> torch.Tensor:
    """In place: the mean over ranks (identity in a single process). Returns t."""
    if world_size() > 1:
        all_reduce_sum_(t).div_(world_size())
    return t


def all_reduce_grads_(params) -> None:
    """Average the gradients over ranks: one flat all-reduce (what DDP does, without wrapping the module, whose
    act/evaluate/value methods are not forward()). Every rank must hold grads for the same parameters."""
    if world_size() == 1:
        return
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return
    flat = all_reduce_mean_(torch.cat([g.reshape(-1) for g in grads]))
    offset = 0
    for g in grads:
        g.copy_(flat[offset:offset + g.numel()].view_as(g))
        offset += g.numel()


def broadcast_module_(module: nn.Module, src: int = 0) -> None:
    """Copy rank src's parameters and buffers to every rank (so all ranks start from the same network)."""
    if world_size() == 1:
        return
    import torch.distributed as dist
    with torch.no_grad():
        for t in list(module.parameters()) + list(module.buffers()):
            dist.broadcast(t.data, src)


def broadcast_object(obj, src: int = 0):
    """Rank src's picklable value on every rank (e.g. the stop decision, so all ranks leave the loop together)."""
    if world_size() == 1:
        return obj
    import torch.distributed as dist
    box = [obj]
    dist.broadcast_object_list(box, src)
    return box[0]


def _global_moments(count: int, mean: torch.Tensor, var: torch.Tensor):
    """(count, mean, biased var) of the union of every rank's batch (Chan et al.: sum of n, of n*mean, then of
    n*var + n*(mean_i - mean)^2), in float64."""
    n = all_reduce_sum_(torch.tensor(float(count), dtype=torch.float64, device=mean.device))
    g_mean = all_reduce_sum_(mean * count) / n
    m2 = all_reduce_sum_(var * count + (mean - g_mean).square() * count)
    return n, g_mean, m2 / n


# ----------------------------------------------------------------------------------------------------------------------
# 8. `python models.py --bench`: the PPO update's network cost, step loop against segments


def bench_sequence(device: str, batch_rows: int = 2048, seq_len: int = 16, reps: int = 10,
                   episode_steps: float = 70.0, checkpoint: str = "checkpoints/teacher.pt") -> list[dict]:
    """Seconds per forward + backward of ActorCritic.evaluate on one PPO minibatch (batch_rows sequences of seq_len
    steps; train_teacher's default 8192 x 32 / 8 samples), with the RNNs run as a step loop and as segments.
    Episodes start at random with mean length episode_steps (the first GPU run's mean episode was 70 steps). The
    network's sizes are the checkpoint's when it exists, else the defaults with its observation sizes unknown."""
    if os.path.isfile(checkpoint):
        agent, _ = load_policy(checkpoint, "cpu", "teacher")
        desc = agent.describe()
        obs_dims, num_actions, cfg = desc["obs_dims"], desc["num_actions"], agent.cfg
    else:
        obs_dims, num_actions, cfg = {"policy": 128, "critic": 192}, 22, ActorCriticCfg()
    gen = torch.Generator().manual_seed(0)
    obs = {k: torch.randn(seq_len, batch_rows, d, generator=gen).to(device) for k, d in obs_dims.items()}
    starts = (torch.rand(seq_len, batch_rows, generator=gen) < 1.0 / episode_steps).to(device)
    actions = torch.randn(seq_len, batch_rows, num_actions, generator=gen).clamp(-1, 1).to(device)
    out = []
    for segments in (False, True):
        torch.manual_seed(0)
        agent = ActorCritic(obs_dims, num_actions, dataclasses.replace(cfg, rnn_segments=segments)).to(device)
        hidden = agent.initial_hidden(batch_rows, device)
        sync = torch.cuda.synchronize if str(device).startswith("cuda") else (lambda: None)

        def once():
            ev = agent.evaluate(obs, hidden, starts, actions)
            (ev.log_prob.mean() + ev.value.square().mean()).backward()

        once()  # warm-up (cuDNN plans, allocator)
        sync()
        t0 = time.perf_counter()
        for _ in range(reps):
            once()
        sync()
        out.append({"rnn_segments": segments, "device": str(device), "batch_rows": batch_rows, "seq_len": seq_len,
                    "segments_per_row": round(float(starts[1:].sum().item()) / batch_rows + 1, 3),
                    "ms_per_minibatch": round(1000 * (time.perf_counter() - t0) / reps, 2)})
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="time the PPO update's network pass: step loop vs segments")
    parser.add_argument("--bench", action="store_true")
    parser.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--rows", type=int, default=2048)
    parser.add_argument("--reps", type=int, default=10)
    args = parser.parse_args()
    if args.bench:
        import json
        for row in bench_sequence(args.device, args.rows, reps=args.reps):
            print(json.dumps(row), flush=True)
