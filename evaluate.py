"""Evaluate a catching policy: success rates with 95% intervals, a failure taxonomy, plots, a video.

    python evaluate.py                                      # checkpoints/teacher.pt on the 12 training objects
    python evaluate.py --novel                              # the 18 novel objects (results/novel)
    python evaluate.py --policy still --out results/still   # the baseline: zero actions, the robot holds still
    python evaluate.py --checkpoint runs/teacher_v1/best.pt --out results/v1 --video results/v1/catches.mp4
    python evaluate.py --view                               # watch in the browser (viser, 127.0.0.1:8080)
    python evaluate.py --record results/train/episodes.npz  # save the shown worlds' episodes ...
    python evaluate.py --replay results/train/episodes.npz  # ... and play them back later (no checkpoint needed)
    python evaluate.py --test                               # also assert: finite obs/actions, every toss finished
Every option: python evaluate.py --help.

Protocol. `--num-envs` worlds (64) with every randomisation of training on (observation noise, latency, masses,
friction, gains, gravity, start poses) and both curricula off at the full throw ranges, the objects thrown in turn
(the n-th toss begun, over all worlds, throws object n mod the object count: CatchEnvCfg.object_order = "cycle").
Episodes are counted by launch: the first `--episodes-per-object` tosses thrown of every object count, whatever
their outcome, and the run goes on until every counted one has ended, so short (failed) episodes are not
over-represented. Then the 25 fixed benchmark tosses (assets/benchmark_tosses.json, training objects, one per world,
nominal physics, each world's first outcome), identical on every run. Actions are the policy's means; the recurrent
state of a world is zeroed when its episode ends.

Per episode, tracked on the device over all worlds at once: touches of the robot (> 0.05 N on the object from any
robot shape, or a velocity change within a step that gravity does not explain, since the contact sensor sees only
the last substep) and their separate phases, whether the object was "in hand" (centre within cfg.hold_radius of the
palm centre), whether it bounced off (touched, then moving away from the palm at > 0.5 m/s beyond 0.15 m), the
longest in-hand stretch, and the force-closure score at the first in-hand moment. Failures are classified, in order:
    missed               never touched the robot (it may have flown through the hold radius)
    dropped_during_hold  in hand for at least half the hold period at a stretch, then lost
    ricochet             touched, never in hand: bounced away, or knocked aside / down (`bounced` tells which)
    slipped              in hand (and touched), lost before half the hold period
    blowup               the world's physics blew up (only where the env reports it per world, info["blowup"])
Saves among successes: recaught (>= 2 contact phases: a bounce or a fumble, then the catch) and regrasped (the
in-hand flag went off and on again).

Outputs in --out (default results/train or results/novel): results.json, results.md, success_vs_speed.png (both
splits when the other split's results.json sits in a sibling folder), success_per_object.png, failures.png.
`--policy student` loads a train_student.py checkpoint (load_student) and turns the env's depth camera on at the
student's image size.
"""
from __future__ import annotations

import dataclasses
import datetime
import glob
import gzip
import json
import math
import os
import platform
import random
import shlex
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch

from models import ActorCritic, CheckpointError, config_from_args, load_policy, reset_hidden

ROOT = os.path.dirname(os.path.abspath(__file__))
DEFAULT_CHECKPOINT = "checkpoints/teacher.pt"
BENCHMARK_SEED = 0  # the benchmark's env RNG (observation noise, latencies) is reseeded with this: same every run
SPEED_BINS = ((0.5, 2.0), (2.0, 4.0), (4.0, 6.0), (6.0, 8.0), (8.0, 10.0))  # m/s; the paper throws at 0.5-9 m/s
# what limits a catch: how far the palm must travel (its centre at launch -> the toss target), and in how long
REACH_BINS = ((0.0, 0.1), (0.1, 0.2), (0.2, 0.3), (0.3, 0.4), (0.4, math.inf))  # m
FLIGHT_BINS = ((0.0, 0.5), (0.5, 0.75), (0.75, 1.0), (1.0, math.inf))  # s from launch to the target
FAILURE_CLASSES = ("missed", "ricochet", "slipped", "dropped_during_hold", "blowup")
TOUCH_FORCE = 0.05  # N on the object from any robot shape counts as a touch (= the env's floor-contact threshold)
BOUNCE_SPEED = 0.5  # m/s away from the palm centre, after a touch ...
BOUNCE_DIST = 0.15  # m ... and this far from it: the object bounced off
KICK_SPEED = 0.1  # m/s of velocity change beyond gravity's within one control step: a touch the sensor missed


@dataclass
class EvalArgs:
    checkpoint: str = DEFAULT_CHECKPOINT  # policy checkpoint (train_teacher.py writes runs/<name>/best.pt)
    policy: str = "teacher"  # "teacher" (train_teacher.py checkpoint) | "student" (train_student.py, depth camera) |
    #                          "still" (zero actions, no checkpoint: the baseline) | "scripted" (arm still, the hand
    #                          closing on the object's latency-corrected arrival: the stronger baseline)
    novel: bool = False  # evaluate the 18 novel objects (CatchEnvCfg(split="novel")) instead of the 12 training ones
    manifest: str | None = None  # object manifest; None -> the project's (assets/objects/manifest.json)
    out: str | None = None  # output folder; None -> results/train or results/novel
    seed: int = 0  # seeds python, numpy, torch and CatchEnvCfg.seed before the env is built
    episodes_per_object: int = 50  # tosses counted per object: its first this many launched, each followed to its end
    # each world's first this many episodes are played and not counted: 0, the protocol, counts the first throw after
    # the reset too (at 512 worlds 512 of the 600), a state a training run sees once per world; 1 counts the
    # episodes that follow another, as training's do (a diagnosis)
    warmup_episodes: int = 0
    # draw the counted throws (and each one's randomised physics) up front from the seed, the n-th launch taking the
    # n-th (CatchEnvCfg.toss_table): two policies at one seed then meet the same throws, and results.json lists each
    # throw's outcome by its index ("throws"), so their reports pair throw by throw. Off: the protocol as before,
    # each throw drawn as its world frees up (the same distributions; two policies meet different throws)
    paired_tosses: bool = False
    throw_stage: float = 1.0  # throw curriculum stage of the throws, 0-1: 1 = the paper's full ranges (the protocol);
    #                           lower: that stage's easier throws, what a run trains on there (a diagnosis)
    overhand_share: float | None = None  # share of overhand throws in the randomised evaluation; None -> the
    #                                      protocol's (CatchEnvCfg.overhand_share, 0.5); 1 or 0: one mode alone
    num_envs: int = 64  # parallel worlds of the randomised evaluation
    device: str | None = None  # "cuda:0" | "cpu"; None -> cuda:0 when available
    bench_tosses: str | None = "assets/benchmark_tosses.json"  # the fixed tosses; none -> skip the benchmark
    max_steps: int = 20000  # safety cap on env steps of the randomised evaluation (~2000 are needed at 64 worlds)
    video: str | None = None  # MP4 (GIF without ffmpeg) of a few worlds seen from the side, outcome written on it
    video_worlds: int = 4  # worlds filmed
    video_episodes: int = 2  # episodes per filmed world
    video_size: tuple[int, ...] = (160, 120)  # px, width height
    video_only: bool = False  # only film: the first video_worlds benchmark tosses, replayed (a reproducible clip)
    view: bool = False  # live viewer in the browser (viser) during the randomised evaluation
    host: str = "127.0.0.1"  # viewer address; 0.0.0.0 opens it to the network
    port: int = 8080  # viewer port
    view_worlds: int = 16  # worlds shown (and recorded)
    record: str | None = None  # save the shown worlds' episodes to this .npz (viewer.replay plays them)
    replay: str | None = None  # play a --record file back in the viewer and exit (nothing is evaluated)
    test: bool = False  # assert finite observations/actions, finished benchmark tosses, consistent counts
    # sigma (action units) of Gaussian noise added to the policy's action means (unclamped, as training adds it)
    # before the env's clamp: a diagnosis, the policy as its training drives the worlds (a student's DAgger collection
    # acts with train_student.py's action noise, sigma 0.37 unless StudentCfg.action_std says otherwise); 0: the
    # protocol (deterministic actions)
    action_noise: float = 0.0
    # a detecting student's camera renders at this many (odd) times its image's size per side for the object's
    # detection (CatchEnvCfg.detect_supersample; its image is unchanged); None -> the student's trained value (1)
    detect_supersample: int | None = None
    # a diagnosis: CatchEnvCfg fields set for this evaluation, each KEY=VALUE with VALUE in JSON, e.g. noise_obj_vel=0
    # (the object's velocity observed exactly) or obs_latency_steps=[1,1] (20 ms old observations); () the protocol
    env_set: tuple[str, ...] = ()
    # a diagnosis: the teacher's or student's hand actions become the closed hand's from the step the object, observed
    # and carried forward over the latency (as --policy scripted sees it), comes within this many m of the palm
    # centre, to the episode's end (ClosingHand); None: the protocol (the policy's own hand)
    close_on_arrival: float | None = None


def parse_env_set(items) -> dict:
    """--env-set's KEY=VALUE strings as CatchEnvCfg keyword arguments; ValueError on an unknown field or bad value."""
    from env import CatchEnvCfg
    fields = {f.name for f in dataclasses.fields(CatchEnvCfg)}
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"--env-set takes KEY=VALUE with KEY a CatchEnvCfg field, got {item!r}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            raise ValueError(f"--env-set {key}: VALUE must be JSON (a number, [lo, hi], \"text\"), got {text!r}") from None
        out[key] = tuple(value) if isinstance(value, list) else value
    return out


# ----------------------------------------------------------------------------------------------------------------------
# Statistics


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float] | None:
    """Wilson score interval of a binomial rate k/n (95% for z = 1.96); None when n = 0."""
    if n == 0:
        return None
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def rate_entry(k: int, n: int) -> dict:
    ci = wilson(k, n)
    return {"episodes": int(n), "successes": int(k), "rate": k / n if n else None,
            "ci95": list(ci) if ci else None}


def share_entry(count: int, total: int) -> dict:
    """count as a share of total (e.g. one failure class of all failures), with its Wilson interval."""
    return {"count": count, "share": count / total if total else None,
            "ci95": list(wilson(count, total)) if total else None}


def speed_bin_labels() -> list[str]:
    return [f"{lo:g}-{hi:g}" for lo, hi in SPEED_BINS]


def bin_labels(bins) -> list[str]:
    return [f">{lo:g}" if math.isinf(hi) else f"{lo:g}-{hi:g}" for lo, hi in bins]


def bin_index(values: np.ndarray, bins) -> np.ndarray:
    """Bin index of each value; below the first bin -> 0, above the last -> the last."""
    return np.searchsorted(np.array([hi for _, hi in bins[:-1]]), values, side="right")


def speed_bin(speed: np.ndarray) -> np.ndarray:
    """Bin index of each launch speed; below the first bin -> 0, above the last -> the last."""
    return bin_index(speed, SPEED_BINS)


# ----------------------------------------------------------------------------------------------------------------------
# Policies: callables policy(obs, env, starts) -> actions (N, A) in [-1, 1]; starts[w]: obs[w] opens a new episode


# the physics step a policy learned at (the committed student: 8 x 2.5 ms, the default before the thirty-fourth
# session; the committed teacher: 6 x 3.33 ms since its update 1081)
TRAINED_PHYSICS_FIELDS = ("physics_dt", "substeps", "collide_every")
# CatchEnvCfg fields a policy is evaluated with as it was trained: its start poses, what its actions mean, its physics
# (the object's contacts: every checkpoint before the thirty-fifth session learned under "max" and "variant_default")
TRAINED_ENV_FIELDS = ("overhand_pose", "arm_action", "arm_action_scale", "palm_speed", "palm_rate", "ik_damping",
                      "ik_rotation_weight", "object_friction_rule", "object_solref", "detect_vel_frames",
                      "detect_supersample") + \
    TRAINED_PHYSICS_FIELDS


class RecurrentPolicy:
    """Deterministic actions (the Gaussian means) of an ActorCritic; the GRU/LSTM state of a world is zeroed at the
    first observation of each of its episodes."""

    def __init__(self, agent: ActorCritic, path: str = "", trained_env: dict | None = None, update: int | None = None):
        self.agent = agent.eval()
        self.path = path
        self.update = update  # the PPO update the checkpoint was saved at (None: not saved), named in the report
        self.hidden = None
        self.trained_env = trained_env or {}  # the CatchEnvCfg the checkpoint's run used ({}: unknown)

    def env_overrides(self) -> dict:
        """The CatchEnvCfg fields that are part of what was learned: the start poses, the action's meaning, the physics
        step."""
        return {k: self.trained_env[k] for k in TRAINED_ENV_FIELDS if k in self.trained_env}

    def check_env(self, env) -> None:
        """The network's observation sizes and action count must be the env's (CheckpointError otherwise)."""
        check_agent_fits(self.agent.describe(), env, self.path)

    @torch.no_grad()
    def mean(self, obs: dict, env, starts: torch.Tensor) -> torch.Tensor:
        """The action mean before the env's clamp (unbounded): what training adds its noise to."""
        if self.hidden is None or self.hidden["actor"].shape[1] != env.num_envs:
            self.hidden = self.agent.initial_hidden(env.num_envs, starts.device)
        self.hidden = reset_hidden(self.hidden, starts)
        action, self.hidden = self.agent.act_deterministic(obs, self.hidden)
        self.last_mean = action  # for EpisodeTracker's count of means past the clamp
        return action

    def __call__(self, obs: dict, env, starts: torch.Tensor) -> torch.Tensor:
        return self.mean(obs, env, starts).clamp(-1.0, 1.0)


def check_agent_fits(desc: dict, env, path: str) -> None:
    """The saved network's observation sizes and action count must be the env's."""
    obs_dims, num_actions = desc.get("obs_dims", {}), desc.get("num_actions")
    wrong = {k: (v, env.obs_dims.get(k)) for k, v in obs_dims.items() if env.obs_dims.get(k) != v}
    if wrong or num_actions != env.num_actions:
        raise CheckpointError(f"checkpoint {path!r} was trained on another observation/action layout: "
                              f"obs dims (checkpoint, env) {wrong or 'match'}, actions {num_actions} vs env "
                              f"{env.num_actions}")


def load_teacher(path: str, device) -> RecurrentPolicy:
    """A train_teacher.py checkpoint -> deterministic policy (check it against the env with .check_env(env)).
    Raises CheckpointError with one clear line."""
    if not os.path.isfile(path) and os.path.normpath(path) == os.path.normpath(DEFAULT_CHECKPOINT):
        raise CheckpointError(f"checkpoint {path!r} does not exist: train one with `python train_teacher.py --name "
                              f"teacher_v1`, then copy runs/teacher_v1/best.pt to {DEFAULT_CHECKPOINT} or pass "
                              "--checkpoint runs/teacher_v1/best.pt")
    from env import saved_env_cfg
    agent, payload = load_policy(path, "cpu", "teacher")
    return RecurrentPolicy(agent.to(device), path, saved_env_cfg(payload.get("config", {}).get("env")),
                           payload.get("update"))


class StudentRecurrentPolicy:
    """The depth student (models.StudentPolicy): action means from obs["depth"] and obs["proprio"], its GRU state
    zeroed at the first observation of each episode."""

    def __init__(self, student, path: str = "", trained_env: dict | None = None, trained_cfg: dict | None = None,
                 update: int | None = None):
        self.student = student.eval()
        self.path = path
        self.update = update  # the update the checkpoint was saved at (None: not saved), named in the report
        self.hidden = None
        self.trained_env = trained_env or {}  # the CatchEnvCfg the checkpoint's run used ({}: unknown)
        self.trained_cfg = trained_cfg or {}  # the StudentCfg of that run, as saved ({}: unknown)

    def env_overrides(self) -> dict:
        """The CatchEnvCfg fields the student's inputs need: the depth camera at its trained size, range and aim."""
        _, h, w = self.student.obs_dims["depth"]
        cfg = self.student.cfg
        aim = {"depth_camera_target": tuple(self.trained_env["depth_camera_target"])} \
            if "depth_camera_target" in self.trained_env else {}
        return {"depth": True, "depth_width": int(w), "depth_height": int(h), "depth_near": cfg.depth_near,
                "depth_far": cfg.depth_far, **aim, "proprio_object": self.trained_env.get("proprio_object", "none"),
                **{k: self.trained_env[k] for k in TRAINED_ENV_FIELDS if k in self.trained_env}}

    def check_env(self, env) -> None:
        dims = self.student.obs_dims
        env_depth = tuple(env.obs_dims.get("depth", ())) or None
        if env_depth != tuple(dims["depth"]) or env.obs_dims.get("proprio") != dims["proprio"] or \
                env.num_actions != self.student.num_actions:
            raise CheckpointError(f"student checkpoint {self.path!r} needs depth {tuple(dims['depth'])}, proprio "
                                  f"{dims['proprio']} and {self.student.num_actions} actions; the env has depth "
                                  f"{env_depth}, proprio {env.obs_dims.get('proprio')}, {env.num_actions} actions "
                                  "(build it with CatchEnvCfg(**policy.env_overrides()))")

    @torch.no_grad()
    def mean(self, obs: dict, env, starts: torch.Tensor) -> torch.Tensor:
        """The action mean before the env's clamp (unbounded): what DAgger adds its noise to."""
        if self.hidden is None or self.hidden.shape[1] != env.num_envs:
            self.hidden = self.student.initial_hidden(env.num_envs, starts.device)
        self.hidden = reset_hidden(self.hidden, starts)
        action, _, self.hidden = self.student.step({"depth": obs["depth"], "proprio": obs["proprio"]}, self.hidden)
        self.last_mean = action
        return action

    def __call__(self, obs: dict, env, starts: torch.Tensor) -> torch.Tensor:
        return self.mean(obs, env, starts).clamp(-1.0, 1.0)


def load_student(path: str, device) -> StudentRecurrentPolicy:
    """A train_student.py checkpoint -> deterministic depth policy. Raises CheckpointError with one clear line."""
    from env import saved_env_cfg
    student, payload = load_policy(path, "cpu", "student")
    return StudentRecurrentPolicy(student.to(device), path, saved_env_cfg(payload.get("env_cfg")),
                                  payload.get("config"), payload.get("update"))


class StillPolicy:
    """The baseline every learned policy must beat: zero actions, so the arm holds its start pose (arm actions are
    joint velocities) and the hand its mid-range targets. A palm-up start already catches some falling throws."""

    path = "(none: --policy still)"

    def check_env(self, env) -> None:
        pass

    def __call__(self, obs: dict, env, starts: torch.Tensor) -> torch.Tensor:
        return torch.zeros(env.num_envs, env.num_actions, device=starts.device)


def load_still(path: str, device) -> StillPolicy:
    return StillPolicy()  # no checkpoint: --checkpoint is ignored


def closed_since_arrival(closed: torch.Tensor, obs: dict, env, starts: torch.Tensor, radius: float) -> torch.Tensor:
    """(N,) bool: the worlds whose object, as obs["policy"] shows it (the teacher's noisy, delayed view, a student's
    env's too) carried forward ballistically over the observed latency, has come within radius (m) of the palm centre
    in this episode (closed: last step's)."""
    o = obs["policy"]
    lag = env.obs_field(o, "obs_latency_s")  # (N, 1) s
    rel = env.obs_field(o, "obj_minus_palm") + env.obs_field(o, "obj_vel") * lag \
        + 0.5 * env.obs_field(o, "gravity") * lag ** 2  # where the object is now, relative to the palm then
    thrown = env.obs_field(o, "thrown")[:, 0] > 0.5
    return (closed & ~starts & thrown) | ((rel.norm(dim=-1) < radius) & thrown)


class ClosingHand:
    """A diagnosis (--close-on-arrival R): the policy drives the arm, and the hand until the object arrives; from the
    step the object, seen as ScriptedCatcher sees it, comes within R of the palm centre to the episode's end, the
    hand's actions are the closed hand's. Would closing at the arrival keep the objects a policy's open hand lets
    slip? The policy still runs every step, its recurrent state too, and sees the hand it did not ask for."""

    def __init__(self, policy, radius: float):
        self.policy, self.radius = policy, float(radius)
        self.closed = self.hand_closed = None

    def __getattr__(self, name):  # path, check_env, ...: the wrapped policy's
        return getattr(self.policy, name)

    def __call__(self, obs: dict, env, starts: torch.Tensor) -> torch.Tensor:
        action = self.policy(obs, env, starts)
        if self.closed is None or self.closed.shape[0] != env.num_envs:
            import scene
            self.closed = torch.zeros(env.num_envs, dtype=torch.bool, device=action.device)
            self.hand_closed = env.hand_action_for(scene.HAND_CLOSED).to(action.device)
        self.closed = closed_since_arrival(self.closed, obs, env, starts, self.radius)
        action = action.clone()
        action[:, 6:] = torch.where(self.closed.unsqueeze(-1), self.hand_closed, action[:, 6:])
        return action


class StillOpenHand:
    """The arm at its start pose (zero actions), the hand open: ScriptedCatcher's policy until the arrival."""

    def __init__(self):
        self.action = None

    def __call__(self, obs: dict, env, starts: torch.Tensor) -> torch.Tensor:
        if self.action is None or self.action.shape[0] != env.num_envs:
            import scene
            self.action = torch.zeros(env.num_envs, env.num_actions, device=starts.device)
            self.action[:, 6:] = env.hand_action_for(scene.HAND_OPEN).to(starts.device)
        return self.action


class ScriptedCatcher(ClosingHand):
    """A stronger baseline, from the teacher's own (noisy, delayed) observations: the arm holds its start pose; the
    hand closes, and stays closed, once the object's observed position, carried forward ballistically over the
    observed latency, is within `radius` of the palm centre. On slow lobs into the palm-up hand this catches as well
    as closing on the true, undelayed distance (`python docs/overhand_diagnosis.py --palm-lobs`); a learned policy
    must beat it."""

    path = "(none: --policy scripted)"

    def __init__(self, radius: float = 0.15):
        super().__init__(StillOpenHand(), radius)

    def check_env(self, env) -> None:
        pass


def load_scripted(path: str, device) -> ScriptedCatcher:
    return ScriptedCatcher()  # no checkpoint: --checkpoint is ignored


class NoisyPolicy:
    """A policy acting with Gaussian noise of std sigma on every action, clamped to [-1, 1] as the env would
    (--action-noise). The noise goes on the unclamped mean where the policy has one (`mean`: the teacher and the
    student), as in training: a mean past the bound stays mostly on it. Its own generator: the noise takes no draws
    from torch's global stream."""

    def __init__(self, policy, sigma: float, seed: int = 0):
        self.policy, self.sigma, self.seed = policy, float(sigma), seed
        self.gen = None

    def __getattr__(self, name):  # path, check_env, ...: the wrapped policy's
        return getattr(self.policy, name)

    def __call__(self, obs: dict, env, starts: torch.Tensor) -> torch.Tensor:
        action = self.policy.mean(obs, env, starts) if hasattr(self.policy, "mean") else self.policy(obs, env, starts)
        if self.gen is None:
            self.gen = torch.Generator(device=action.device).manual_seed(self.seed + 104729)
        noise = torch.randn(action.shape, generator=self.gen, device=action.device, dtype=action.dtype)
        return (action + self.sigma * noise).clamp(-1.0, 1.0)


POLICY_LOADERS = {"teacher": load_teacher, "student": load_student, "still": load_still, "scripted": load_scripted}


# ----------------------------------------------------------------------------------------------------------------------
# Episode tracking: per-world torch state, updated every step over all worlds; records gathered at `done`


# record fields: name -> dtype of the device buffers
RECORD_FIELDS = {
    "world": torch.long, "object": torch.long, "scale": torch.float32, "mode": torch.float32, "speed": torch.float32,
    "success": torch.bool, "time_out": torch.bool, "touched": torch.bool, "phases": torch.long,
    "in_hand": torch.bool, "in_hand_entries": torch.long, "bounced": torch.bool, "held_max": torch.long,
    "fc_first": torch.float32, "fc_max": torch.float32, "min_dist": torch.float32, "length": torch.float32,
    "blowup": torch.bool, "reach": torch.float32, "flight": torch.float32,
    # the first touch: the object's speed relative to the palm centre just before it (m/s), the palm centre's own
    # speed then (m/s), and whether only outer shapes (palm back, adapter, arm links) felt it; NaN / False untouched
    "impact_speed": torch.float32, "palm_speed_at_touch": torch.float32, "first_touch_outer": torch.bool,
    "tips_palm_at_touch": torch.float32,  # m, mean fingertip pad to palm centre then: how closed the hand was
    "impact_angle": torch.float32,  # deg between that relative velocity and into-the-palm (-normal): 0 = head-on
    # the episode's index in its world: 0 = the world's first, thrown at the reset with no wait before it (at 512
    # worlds most counted episodes are; training sees mostly later ones, each after a wait of 1-8 steps)
    "world_episode": torch.long,
    "toss_index": torch.long,  # the episode's throw in launch order over all worlds (its row of --paired-tosses' table)
}


class EpisodeTracker:
    """Follows every world's current episode and writes one record per counted episode when it ends.

    `counted[w]`: the episode now in world w counts: it was launched while `accepting` was True and, with a `quota`,
    among the first `quota` tosses launched of its object (ranked in launch order on the device). Records are written
    into preallocated device buffers by index (finished worlds to their rows, the others to a spare last row), so
    no step needs a host sync; `sync()` (called every few steps) reads the record count and grows the buffers.
    """

    def __init__(self, env, capacity: int = 1024, quota: int | None = None, warmup: int = 0):
        self.env = env
        self.quota = quota
        self.warmup = warmup  # each world's first this many episodes are played, not counted (nor in the quota)
        N, dev = env.num_envs, env.device
        self.N, self.dev = N, dev
        self.num_objects = len(env.object_names)
        self.capacity = capacity
        self.buf = {k: torch.zeros(capacity + 1, dtype=t, device=dev) for k, t in RECORD_FIELDS.items()}
        self.count = torch.zeros((), dtype=torch.long, device=dev)
        self.per_object = torch.zeros(self.num_objects, dtype=torch.long, device=dev)
        self.launched_per_object = torch.zeros(self.num_objects, dtype=torch.long, device=dev)
        self.nonfinite_obs = torch.zeros((), dtype=torch.long, device=dev)
        self.nonfinite_actions = torch.zeros((), dtype=torch.long, device=dev)
        # action means past the env's clamp (|a| > 1) in live worlds, per action column (reported per ACTION_GROUPS
        # group): where a policy's mean lies there, its sampled actions in training mostly clamp to the bound too and
        # explore nothing
        self.past_bound = torch.zeros(env.num_actions, dtype=torch.long, device=dev)
        self.live_steps = torch.zeros((), dtype=torch.long, device=dev)
        self.blowups = torch.zeros((), dtype=torch.long, device=dev)
        from env import BLOWUP_CAUSES
        self.blowup_cause_names = BLOWUP_CAUSES
        self.blowup_causes = torch.zeros(len(BLOWUP_CAUSES), dtype=torch.long, device=dev)
        self.accepting = True
        z = lambda dtype=torch.float32: torch.zeros(N, dtype=dtype, device=dev)  # noqa: E731
        self.state = {"counted": z(torch.bool), "speed": z(), "touched": z(torch.bool), "touching": z(torch.bool),
                      "phases": z(torch.long), "in_hand": z(torch.bool), "in_hand_now": z(torch.bool),
                      "in_hand_entries": z(torch.long), "bounced": z(torch.bool), "held_max": z(torch.long),
                      "fc_first": z(), "fc_max": z(), "min_dist": z(), "prev_dist": z(), "dist_valid": z(torch.bool),
                      "prev_vel": torch.zeros(N, 3, device=dev), "vel_valid": z(torch.bool), "reach": z(), "flight": z(),
                      "impact_speed": z(), "palm_speed_at_touch": z(), "first_touch_outer": z(torch.bool),
                      "tips_palm_at_touch": z(), "impact_angle": z(), "world_episode": z(torch.long),
                      "toss_index": z(torch.long),
                      "prev_palm": torch.zeros(N, 3, device=dev)}
        self.world_launches = z(torch.long)  # throws launched so far in each world
        self.prev_waiting = env.waiting.clone()

    # -- episode starts --
    def launched(self, worlds: torch.Tensor) -> None:
        """Fresh tracking for worlds whose object was just thrown; they count while accepting (and within quota)."""
        s, env = self.state, self.env
        palm_pos = env.frames()[0]  # still the start pose: the throw has only just left
        eligible = self.world_launches >= self.warmup  # past its world's warm-up episodes
        counted = eligible & self.accepting
        if self.quota is not None and self.accepting:
            obj = env.variant_object[env.variant].long()
            thrown = torch.nn.functional.one_hot(obj, self.num_objects) * (worlds & eligible).long().unsqueeze(-1)
            rank = (self.launched_per_object + thrown.cumsum(0) - 1).gather(1, obj.unsqueeze(-1)).squeeze(-1)
            counted = eligible & (rank < self.quota)
            self.launched_per_object += thrown.sum(0)
        fresh = {"counted": counted, "speed": env.toss_vel.norm(dim=-1), "fc_first": math.nan,
                 "fc_max": 0.0, "min_dist": math.inf, "reach": (env.toss_target - palm_pos).norm(dim=-1),
                 "flight": env._flight_time(env.toss_start, env.toss_vel, env.toss_target),
                 "impact_speed": math.nan, "palm_speed_at_touch": math.nan, "tips_palm_at_touch": math.nan,
                 "impact_angle": math.nan, "world_episode": self.world_launches, "toss_index": env.toss_index}
        self.world_launches = self.world_launches + worlds.long()
        for k, v in s.items():
            if k in ("prev_vel", "vel_valid", "prev_palm"):
                continue  # set in observe(), after the launch
            s[k] = torch.where(worlds, torch.as_tensor(fresh.get(k, 0), dtype=v.dtype, device=self.dev), v)

    def start(self) -> None:
        """After env.reset(): every world has just been thrown."""
        env, s = self.env, self.state
        self.prev_waiting = env.waiting.clone()
        self.launched(~env.waiting)
        s["prev_vel"] = env.qd[:, 22:25].clone()
        s["vel_valid"] = ~env.waiting
        s["prev_palm"] = env.frames()[0].clone()

    # -- every step --
    def observe(self, obs: dict, actions: torch.Tensor, done: torch.Tensor, info: dict,
                means: torch.Tensor | None = None) -> None:
        """One env step's bookkeeping. means: the policy's action means before the env's clamp where it has them
        (its last_mean), else the actions themselves."""
        env, s, cfg = self.env, self.state, self.env.cfg
        self.nonfinite_obs += (~torch.isfinite(obs["policy"])).sum()
        self.nonfinite_actions += (~torch.isfinite(actions)).sum()
        self.blowups += info["blowups"]
        if "blowup_causes" in info:
            self.blowup_causes += info["blowup_causes"]
        # the episode in a world was live during this physics step unless the world was waiting before it
        live = ~self.prev_waiting
        means = actions if means is None or means.shape != actions.shape else means
        self.past_bound += ((means.abs() > 1.0) & live[:, None]).sum(0)
        self.live_steps += live.sum()
        # a world that ended was reset inside step(): its pose now belongs to the next episode, so its state is read
        # only from worlds still in their episode (the ending step's contact forces still count)
        geo = live & ~done
        force = env.contact_force.norm(dim=-1)  # (N, cols): column 0 is the floor, the rest robot shapes
        inner_touch = (force[:, env.inner_cols] > TOUCH_FORCE).any(-1)
        outer_touch = (force[:, env.outer_cols] > TOUCH_FORCE).any(-1)
        touch = inner_touch | outer_touch
        # the sensor reports the last substep only: a touch in an earlier substep shows as a velocity change other
        # than gravity's (free flight has no other force; a floor contact ends the episode in that step)
        vel = env.qd[:, 22:25]
        kick = (vel - s["prev_vel"] - env.gravity * env.control_dt).norm(dim=-1)
        touch = live & (touch | (geo & s["vel_valid"] & (kick > KICK_SPEED)))
        s["phases"] += (touch & ~s["touching"]).long()
        palm_pos, palm_normal, tip_pos, obj_pos, _, _ = env.frames()
        # the first touch, measured over this step: the object's velocity before it, the palm's mean velocity in it
        first_touch = touch & ~s["touched"]
        palm_vel = (palm_pos - s["prev_palm"]) / env.control_dt
        measured = first_touch & s["vel_valid"]
        rel_vel = s["prev_vel"] - palm_vel
        s["impact_speed"] = torch.where(measured, rel_vel.norm(dim=-1), s["impact_speed"])
        into_palm = -(rel_vel * palm_normal).sum(-1) / rel_vel.norm(dim=-1).clamp_min(1e-6)
        s["impact_angle"] = torch.where(measured, torch.rad2deg(torch.acos(into_palm.clamp(-1.0, 1.0))), s["impact_angle"])
        s["palm_speed_at_touch"] = torch.where(measured, palm_vel.norm(dim=-1), s["palm_speed_at_touch"])
        tips_palm = (tip_pos - palm_pos.unsqueeze(1)).norm(dim=-1).mean(-1)
        s["tips_palm_at_touch"] = torch.where(measured, tips_palm, s["tips_palm_at_touch"])
        s["first_touch_outer"] |= first_touch & outer_touch & ~inner_touch
        s["touched"] |= touch
        s["touching"] = touch
        dist = (obj_pos - palm_pos).norm(dim=-1)
        in_hand = geo & (dist < cfg.hold_radius)
        s["in_hand_entries"] += (in_hand & ~s["in_hand_now"]).long()
        first = in_hand & ~s["in_hand"]
        fc = env.reward_terms(actions, (palm_pos, palm_normal, tip_pos, obj_pos), dist)["force_closure"]
        s["fc_first"] = torch.where(first, fc, s["fc_first"])
        s["fc_max"] = torch.where(in_hand, torch.maximum(s["fc_max"], fc), s["fc_max"])
        s["in_hand"] |= in_hand
        s["in_hand_now"] = in_hand
        away_speed = (dist - s["prev_dist"]) / env.control_dt  # m/s, palm motion included
        s["bounced"] |= geo & s["dist_valid"] & s["touched"] & (away_speed > BOUNCE_SPEED) & (dist > BOUNCE_DIST)
        s["prev_dist"] = dist
        s["dist_valid"] = geo
        s["held_max"] = torch.where(geo, torch.maximum(s["held_max"], env.held_steps), s["held_max"])
        s["min_dist"] = torch.where(geo, torch.minimum(s["min_dist"], dist), s["min_dist"])
        # the ending step's in-hand test happened inside the env: a success was held through its last step
        s["held_max"] = torch.where(done & info["success"], torch.clamp_min(s["held_max"], env.hold_steps),
                                    s["held_max"])

        self._write(done & s["counted"], info)
        launched = (self.prev_waiting | done) & ~env.waiting  # thrown at this step's refresh
        s["counted"] &= ~done
        self.launched(launched)
        s["prev_vel"] = vel.clone()  # after the launch: a thrown world's next step is measured from its throw
        s["vel_valid"] = geo | launched
        s["prev_palm"] = palm_pos  # read after the step's resets: a new episode's is its start pose
        self.prev_waiting = env.waiting.clone()

    def _write(self, rec: torch.Tensor, info: dict) -> None:
        s = self.state
        row = torch.where(rec, self.count + rec.long().cumsum(0) - 1, torch.full_like(self.count, self.capacity))
        values = {"world": torch.arange(self.N, device=self.dev), "object": info["object"], "scale": info["scale"],
                  "mode": info["mode"], "speed": s["speed"], "success": info["success"], "time_out": info["time_out"],
                  "touched": s["touched"], "phases": s["phases"], "in_hand": s["in_hand"],
                  "in_hand_entries": s["in_hand_entries"], "bounced": s["bounced"], "held_max": s["held_max"],
                  "fc_first": s["fc_first"], "fc_max": s["fc_max"], "min_dist": s["min_dist"],
                  "length": info["episode"]["length"],
                  # per-world physics blow-ups, where the env reports them (it counts them in info["blowups"])
                  "blowup": info.get("blowup", torch.zeros_like(info["success"])),
                  "reach": s["reach"], "flight": s["flight"], "impact_speed": s["impact_speed"],
                  "palm_speed_at_touch": s["palm_speed_at_touch"], "first_touch_outer": s["first_touch_outer"],
                  "tips_palm_at_touch": s["tips_palm_at_touch"], "impact_angle": s["impact_angle"],
                  "world_episode": s["world_episode"], "toss_index": s["toss_index"]}
        for k, v in values.items():
            self.buf[k].index_copy_(0, row, v.to(self.buf[k].dtype))
        self.count += rec.sum()
        self.per_object.scatter_add_(0, info["object"].long(), rec.long())

    # -- host side, every few steps --
    def sync(self, steps_ahead: int) -> tuple[int, np.ndarray, bool]:
        """(records so far, records per object, any counted episode still running); grows the buffers so that
        `steps_ahead` more steps of all worlds finishing fit. The one host sync of the loop. With a quota, stops
        accepting once every object has launched its quota."""
        K = self.num_objects
        stacked = torch.cat([self.count.view(1), self.per_object, self.launched_per_object,
                             self.state["counted"].any().long().view(1)]).tolist()
        count, per_object, running = stacked[0], np.array(stacked[1:1 + K]), bool(stacked[-1])
        if self.quota is not None and min(stacked[1 + K:1 + 2 * K]) >= self.quota:
            self.accepting = False
        need = count + self.N * steps_ahead
        if need > self.capacity:
            new_cap = max(need, 2 * self.capacity)
            for k, b in self.buf.items():
                grown = torch.zeros(new_cap + 1, dtype=b.dtype, device=self.dev)
                grown[:self.capacity] = b[:self.capacity]
                self.buf[k] = grown
            self.capacity = new_cap
        return count, per_object, running

    def records(self) -> dict[str, np.ndarray]:
        n = int(self.count.item())
        return {k: b[:n].cpu().numpy() for k, b in self.buf.items()}

    def health(self) -> dict:
        return {"nonfinite_obs": int(self.nonfinite_obs.item()),
                "nonfinite_actions": int(self.nonfinite_actions.item()), "blowups": int(self.blowups.item()),
                "blowup_causes": dict(zip(self.blowup_cause_names, self.blowup_causes.tolist())),
                "actions_past_bound": self.past_bound_shares()}

    def past_bound_shares(self) -> dict[str, float]:
        """Per ACTION_GROUPS group, the share of its live action entries whose mean lay past the clamp."""
        from scene import ACTION_GROUPS
        past, live = self.past_bound.cpu(), max(1, int(self.live_steps.item()))
        return {name: int(past[cols].sum()) / (live * (cols.stop - cols.start)) for name, cols in ACTION_GROUPS.items()}


@torch.no_grad()
def run_episodes(policy, env, episodes_per_object: int | None = None, first_only: bool = False,
                 max_steps: int | None = None, viewer=None, progress: bool = True, check_every: int = 8,
                 desc: str = "episodes", warmup_episodes: int = 0) -> tuple[dict, dict]:
    """Reset env and step it under `policy` until the quota is met; returns (records, health).

    episodes_per_object: count the first this many tosses launched of every object (whatever their outcome).
    first_only: count only the episodes thrown at reset (each world's first outcome: the benchmark).
    warmup_episodes: with episodes_per_object, each world's first this many episodes are played and not counted.
    Either way the loop runs on until every counted episode has ended (or max_steps, with a warning).
    """
    if (episodes_per_object is None) == (not first_only):
        raise ValueError("pass episodes_per_object or first_only=True")
    max_steps = max_steps or (env.max_episode_steps + 2 * env.cfg.refresh_every if first_only else 20000)
    if first_only and warmup_episodes:
        raise ValueError("first_only counts the reset's throws: it has no warm-up")
    tracker = EpisodeTracker(env, capacity=max(1024, 4 * env.num_envs), quota=None if first_only else episodes_per_object,
                             warmup=warmup_episodes)
    obs = env.reset()
    tracker.start()
    if first_only:
        tracker.accepting = False  # the reset's throws are counted; nothing launched later
    starts = torch.ones(env.num_envs, dtype=torch.bool, device=env.device)
    num_objects = len(env.object_names)
    total = env.num_envs if first_only else episodes_per_object * num_objects
    bar = _progress(total, desc) if progress else None
    steps, unfinished = 0, 0
    while True:
        actions = policy(obs, env, starts)
        obs, _, done, info = env.step(actions)
        tracker.observe(obs, actions, done, info, means=getattr(policy, "last_mean", None))
        if viewer is not None:
            viewer.update(env, done, info)
        starts = done.clone()  # the env may reuse its buffer
        steps += 1
        if steps % check_every == 0 or steps >= max_steps:
            count, per_object, running = tracker.sync(check_every)
            done_so_far = count if first_only else int(np.minimum(per_object, episodes_per_object).sum())
            if bar is not None:
                bar.n = min(done_so_far, total)
                bar.set_postfix(steps=steps, episodes=count, refresh=False)
                bar.refresh()
            if not tracker.accepting and not running:
                break
            if steps >= max_steps:
                unfinished = int(tracker.state["counted"].sum().item())
                print(f"WARNING: stopped at max_steps={max_steps} with {unfinished} counted episodes unfinished "
                      f"and objects at {per_object.tolist()} of {episodes_per_object} episodes", file=sys.stderr)
                break
    if bar is not None:
        bar.close()
    health = {**tracker.health(), "env_steps": steps, "unfinished": unfinished}
    return tracker.records(), health


def _progress(total: int, desc: str):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="ep", dynamic_ncols=True, file=sys.stderr)


def prepare_replay(env, seed: int = BENCHMARK_SEED) -> None:
    """Make a toss-file replay start from the same env state every time: the env RNG (observation noise,
    latencies) reseeded, the action-latency history cleared, nominal gravity (the env keeps the last randomised
    gravity in replay mode). Harmless on a freshly built env."""
    env.gen.manual_seed(seed)
    env.act_hist.zero_()
    env.gravity = torch.tensor([0.0, 0.0, -9.81], device=env.device).repeat(env.num_envs, 1)


@torch.no_grad()
def run_tosses(policy, env, seed: int = BENCHMARK_SEED, progress: bool = False) -> tuple[dict, dict]:
    """Each world's first outcome on an env replaying a toss file (CatchEnvCfg(toss_file=...)); records sorted by
    world. Identical tosses every call; identical outcomes too where the simulator is deterministic (CPU)."""
    if env.toss_list is None:
        raise ValueError("run_tosses needs an env replaying a toss file (CatchEnvCfg(toss_file=...))")
    prepare_replay(env, seed)
    records, health = run_episodes(policy, env, first_only=True, progress=progress, desc="benchmark")
    order = np.argsort(records["world"], kind="stable")
    return {k: v[order] for k, v in records.items()}, health


# ----------------------------------------------------------------------------------------------------------------------
# Summaries


def classify(records: dict, hold_steps: int) -> np.ndarray:
    """Outcome of every record: "success" or one of FAILURE_CLASSES (see the module docstring)."""
    n = len(records["success"])
    out = np.full(n, "success", dtype=object)
    blowup = ~records["success"] & records["blowup"]
    fail = ~records["success"] & ~blowup
    missed = fail & ~records["touched"]
    dropped = fail & ~missed & (records["held_max"] >= math.ceil(hold_steps / 2))
    ricochet = fail & ~missed & ~dropped & ~records["in_hand"]
    slipped = fail & ~missed & ~dropped & ~ricochet
    for name, mask in (("missed", missed), ("dropped_during_hold", dropped), ("ricochet", ricochet),
                       ("slipped", slipped), ("blowup", blowup)):
        out[mask] = name
    return out


def summarise(records: dict, object_names: list[str], scales, hold_steps: int) -> dict:
    """Every table of the report from the per-episode records (numpy arrays)."""
    success = records["success"].astype(bool)
    n, k = len(success), int(success.sum())
    outcome = classify(records, hold_steps)
    res = {"success_rate": k / n if n else None, "success_ci95": list(wilson(k, n)) if n else None,
           "episodes": n, "successes": k}

    def table(keys, labels):
        return {label: rate_entry(int(success[keys == i].sum()), int((keys == i).sum())) for i, label in
                enumerate(labels)}

    res["per_object"] = table(records["object"], object_names)
    res["per_speed"] = table(speed_bin(records["speed"]), speed_bin_labels())
    scale_idx = np.array([int(np.argmin([abs(s - x) for s in scales])) for x in records["scale"]], dtype=int)
    res["per_scale"] = table(scale_idx, [f"{s:g}" for s in scales])
    res["per_mode"] = table((records["mode"] < 0.5).astype(int), ["overhand", "underhand"])
    res["per_reach"] = table(bin_index(records["reach"], REACH_BINS), bin_labels(REACH_BINS))
    res["per_flight"] = table(bin_index(records["flight"], FLIGHT_BINS), bin_labels(FLIGHT_BINS))
    res["per_world_episode"] = table(np.minimum(records["world_episode"], 1), ["first", "later"])
    n_fail = n - k
    res["failures"] = {"total": n_fail}
    for name in FAILURE_CLASSES:
        res["failures"][name] = share_entry(int((outcome == name).sum()), n_fail)
    res["failures"]["ricochet"]["bounced_away"] = int(((outcome == "ricochet") & records["bounced"]).sum())
    recaught = success & (records["phases"] >= 2)
    regrasped = success & (records["in_hand_entries"] >= 2)
    res["saves"] = {}
    for name, mask in (("recaught", recaught), ("regrasped", regrasped)):
        c = int(mask.sum())
        res["saves"][name] = {"count": c, "share_of_successes": c / k if k else None,
                              "ci95": list(wilson(c, k)) if k else None}
    fc = records["fc_first"]
    in_hand = records["in_hand"].astype(bool) & np.isfinite(fc)

    def mean(x):
        return float(np.mean(x)) if len(x) else None

    res["force_closure"] = {
        "at_catch_mean_successes": mean(fc[success & in_hand]),  # score at the first in-hand step of caught tosses
        "at_catch_mean_in_hand": mean(fc[in_hand]),  # ... of every toss that reached the hand
        "max_in_hand_mean_successes": mean(records["fc_max"][success]),  # best score while in hand, caught tosses
        "episodes_in_hand": int(in_hand.sum()),
    }
    # how the object met the hand, per outcome: a catch wants a slow approach relative to the palm, and the palm side
    measured = np.isfinite(records["impact_speed"])
    res["first_touch"] = {}
    for name in ("success",) + FAILURE_CLASSES:
        m = (outcome == name) & measured

        def median(field):
            return float(np.median(records[field][m])) if m.any() else None

        res["first_touch"][name] = {
            "episodes": int(m.sum()),
            "impact_speed_median": median("impact_speed"),  # m/s, object relative to palm
            "palm_speed_median": median("palm_speed_at_touch"),  # m/s
            "tips_palm_median": median("tips_palm_at_touch"),  # m
            "impact_angle_median": median("impact_angle"),  # deg
            "outer_only_share": mean(records["first_touch_outer"][m])}
    # the two throw modes fail differently (overhand lags far behind): every outcome's share of each mode's episodes
    overhand = records["mode"] > 0.5
    res["outcome_per_mode"] = {}
    for mode_name, in_mode in (("overhand", overhand), ("underhand", ~overhand)):
        n_mode = int(in_mode.sum())
        entry = {"episodes": n_mode}
        for name in ("success",) + FAILURE_CLASSES:
            entry[name] = share_entry(int((in_mode & (outcome == name)).sum()), n_mode)
        touched = in_mode & measured
        entry["impact_angle_median"] = float(np.median(records["impact_angle"][touched])) if touched.any() else None
        res["outcome_per_mode"][mode_name] = entry
    res["_outcome"] = outcome  # per-record classes, for the benchmark table (removed before writing)
    return res


def benchmark_table(records: dict, object_names: list[str], hold_steps: int, count: int) -> dict:
    """The benchmark tosses one by one (a toss whose world never finished is "unfinished")."""
    outcome = classify(records, hold_steps)
    rows = []
    by_world = {int(w): i for i, w in enumerate(records["world"])}
    for w in range(count):
        i = by_world.get(w)
        if i is None:
            rows.append({"toss": w, "outcome": "unfinished", "success": False})
            continue
        rows.append({"toss": w, "object": object_names[int(records["object"][i])],
                     "scale": round(float(records["scale"][i]), 3),
                     "mode": "overhand" if records["mode"][i] > 0.5 else "underhand",
                     "speed": round(float(records["speed"][i]), 3), "outcome": str(outcome[i]),
                     "success": bool(records["success"][i])})
    k = sum(r["success"] for r in rows)
    return {**rate_entry(k, count), "tosses": rows}


# ----------------------------------------------------------------------------------------------------------------------
# Report: results.json, results.md, plots


def _pct(entry: dict | None) -> str:
    if not entry or entry.get("rate") is None:
        return "–"
    lo, hi = entry["ci95"]
    return f"{100 * entry['rate']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"


def _share(value, ci) -> str:
    if value is None:
        return "–"
    return f"{100 * value:.1f}% [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def write_markdown(res: dict, path: str) -> None:
    from env import CatchEnvCfg  # (imported by the evaluation that made res already)

    meta = res["meta"]
    protocol_share = CatchEnvCfg.overhand_share
    at_update = f", update {meta['checkpoint_update']}" if meta.get("checkpoint_update") is not None else ""
    lines = [f"# Catching evaluation: {meta['split']} objects", "",
             f"`{meta['command']}` · device: {meta['device_name']} · {meta['date']} · git {meta['git_commit'][:10]}",
             "",
             f"Checkpoint `{meta['checkpoint']}` ({meta['policy']}{at_update}), seed {meta['seed']}, "
             f"{meta['num_envs']} worlds, "
             f"{res['episodes']} episodes ({meta['episodes_per_object']} per object), {meta['env_steps']} env steps, "
             f"{meta['wall_s']:.0f} s. Rates: Wilson 95% intervals in brackets."
             + ("" if meta.get("throw_stage", 1.0) >= 1.0 else
                f" **Throws of curriculum stage {meta['throw_stage']:g}** (easier than the protocol's full ranges).")
             + ("" if not meta.get("toss_table") else
                f" Throws drawn up front in launch order ({meta['toss_table']} rows, --paired-tosses): any policy at "
                f"seed {meta['seed']} meets the same ones, listed by outcome in results.json.")
             + ("" if meta.get("overhand_share", protocol_share) == protocol_share else
                f" **Overhand share {meta['overhand_share']:g}** (the protocol's is {protocol_share:g}).")
             + ("" if not meta.get("warmup_episodes") else
                f" **Each world's first {meta['warmup_episodes']} episode(s) not counted** (the protocol counts them).")
             + ("" if not meta.get("action_noise") else
                f" **Actions with Gaussian noise, sigma {meta['action_noise']:g}** (the protocol's are deterministic).")
             + ("" if meta.get("detect_supersample", 1) == 1 else
                f" **The object detected on a render {meta['detect_supersample']}x the image's size per side**"
                " (`--detect-supersample`).")
             + ("" if not meta.get("env_set") else
                f" **Environment changed from the protocol's: {', '.join(meta['env_set'])}** (`--env-set`).")
             + ("" if not meta.get("close_on_arrival") else
                f" **The hand closed from the object's arrival within {meta['close_on_arrival']:g} m of the palm**"
                " (`--close-on-arrival`)."),
             "",
             f"**Success: {_pct(rate_entry(res['successes'], res['episodes']))}** "
             f"({res['successes']} / {res['episodes']})", ""]

    def rate_table(title, entries, key_name):
        lines.extend([f"## {title}", "", f"| {key_name} | episodes | success |", "|---|---:|---|"])
        for name, e in entries.items():
            lines.append(f"| {name} | {e['episodes']} | {_pct(e)} |")
        lines.append("")

    rate_table("Per object", res["per_object"], "object")
    rate_table("Per throw speed (m/s)", res["per_speed"], "speed")
    rate_table("Per object scale", res["per_scale"], "scale")
    rate_table("Overhand vs underhand", res["per_mode"], "mode")
    if "per_reach" in res:  # reports written before these tables lack them
        rate_table("Per reach: palm centre at launch to the toss target (m)", res["per_reach"], "reach")
        rate_table("Per flight time to the target (s)", res["per_flight"], "flight")
    if "per_world_episode" in res:
        rate_table("Per episode of its world (first: thrown at the reset, no wait before it; later: after the wait "
                   "for the next object refresh, as in training)", res["per_world_episode"], "episode")
    f = res["failures"]
    lines.extend(["## Failure taxonomy", "", f"{f['total']} failures.", "", "| class | count | share of failures |",
                  "|---|---:|---|"])
    for name in FAILURE_CLASSES:
        lines.append(f"| {name} | {f[name]['count']} | {_share(f[name]['share'], f[name]['ci95'])} |")
    lines.extend(["", f"Of the ricochets, {f['ricochet']['bounced_away']} bounced away (> {BOUNCE_SPEED} m/s from the "
                  f"palm beyond {BOUNCE_DIST} m); the rest were knocked aside or down."])
    if "first_touch" in res:  # reports written before 2026-12-14 lack it
        num = lambda v, f: "–" if v is None else format(v, f)  # noqa: E731
        lines.extend(["", "## First touch", "",
                      "The object's speed relative to the palm centre just before it first touches the robot, the palm "
                      "centre's own speed then, the angle of that relative velocity off straight into the palm face "
                      "(0 deg: head-on), the mean fingertip-pad distance to the palm centre then (the hand's opening), "
                      "and how often only outer shapes (palm back, adapter, arm links) felt that touch; medians over "
                      "the episodes with a measured touch.", "",
                      "| outcome | episodes | impact speed (m/s) | palm speed (m/s) | angle off the palm normal (deg) | "
                      "fingertips to palm (cm) | outer shapes only |", "|---|---:|---:|---:|---:|---:|---:|"])
        for name, e in res["first_touch"].items():
            tips_cm = None if e.get("tips_palm_median") is None else 100 * e["tips_palm_median"]
            lines.append(f"| {name} | {e['episodes']} | {num(e['impact_speed_median'], '.2f')} | "
                         f"{num(e['palm_speed_median'], '.2f')} | {num(e.get('impact_angle_median'), '.0f')} | "
                         f"{num(tips_cm, '.1f')} | "
                         f"{num(e['outer_only_share'], '.0%')} |")
    if "outcome_per_mode" in res:  # reports written before 2026-12-15 lack it
        classes = ("success",) + FAILURE_CLASSES
        lines.extend(["", "## Outcomes per throw mode", "",
                      "Each outcome's share of the mode's episodes, and the median angle off the palm normal at the "
                      "first touch (as above) of the mode's episodes with a measured touch.", "",
                      "| mode | episodes | " + " | ".join(classes) + " | angle at first touch (deg) |",
                      "|---|---:|" + "---:|" * (len(classes) + 1)])
        for mode_name, e in res["outcome_per_mode"].items():
            shares = " | ".join("–" if e[c]["share"] is None else f"{100 * e[c]['share']:.1f}%" for c in classes)
            angle = e["impact_angle_median"]
            lines.append(f"| {mode_name} | {e['episodes']} | {shares} | {'–' if angle is None else f'{angle:.0f}'} |")
    s = res["saves"]
    lines.extend(["", "## Saves", "", "| save | count | share of successes |", "|---|---:|---|"])
    for name, e in s.items():
        lines.append(f"| {name} | {e['count']} | {_share(e['share_of_successes'], e['ci95'])} |")
    fc = res["force_closure"]
    fmt = lambda v: "–" if v is None else f"{v:.4f}"  # noqa: E731
    lines.extend(["", "## Force closure", "",
                  f"Mean score at the first in-hand step: caught tosses {fmt(fc['at_catch_mean_successes'])}, every "
                  f"toss that reached the hand {fmt(fc['at_catch_mean_in_hand'])} ({fc['episodes_in_hand']} tosses). "
                  f"Mean of the best in-hand score, caught tosses: {fmt(fc['max_in_hand_mean_successes'])}.", ""])
    b = res.get("benchmark")
    if b:
        lines.extend([f"## Benchmark tosses ({b['file']})", "",
                      f"**{_pct(b)}** ({b['successes']} / {b['episodes']})", "",
                      "| # | object | scale | mode | speed (m/s) | outcome |", "|---:|---|---:|---|---:|---|"])
        for r in b["tosses"]:
            cells = [r["toss"]] + [r.get(k, "–") for k in ("object", "scale", "mode", "speed")] + [r["outcome"]]
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        lines.append("")
    h = res["health"]
    causes = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in h.get("blowup_causes", {}).items() if v)
    lines.extend(["## Health", "", f"Physics blow-ups {h['blowups']}{f' ({causes})' if causes else ''}, "
                  f"non-finite observations {h['nonfinite_obs']}, "
                  f"non-finite actions {h['nonfinite_actions']}, unfinished counted episodes {h['unfinished']}."
                  + (" Action means past the env's clamp (|a| > 1, live worlds): " + ", ".join(
                      f"{name} {100 * share:.1f}%" for name, share in h["actions_past_bound"].items()) + "."
                     if "actions_past_bound" in h else ""), ""])
    with open(path, "w") as fh:
        fh.write("\n".join(lines))


def read_report_json(path: str):
    """A report's results.json, or its results.json.gz (the tracked reports are gzipped by docs/shrink_tree.py)."""
    with (gzip.open(path, "rt") if path.endswith(".gz") else open(path)) as f:
        return json.load(f)


def _other_split_results(out_dir: str, split: str) -> dict | None:
    """The newest results.json (or results.json.gz) of the other split in a folder next to out_dir."""
    parent = os.path.dirname(os.path.abspath(out_dir))
    found, pattern = [], os.path.join(parent, "*", "results.json")
    for p in glob.glob(pattern) + glob.glob(pattern + ".gz"):
        if os.path.abspath(os.path.dirname(p)) == os.path.abspath(out_dir):
            continue
        try:
            r = read_report_json(p)
        except (OSError, ValueError, EOFError):  # gzip.BadGzipFile is an OSError
            continue
        if r.get("meta", {}).get("split") not in (None, split) and "per_speed" in r:
            found.append((os.path.getmtime(p), r))
    return max(found, key=lambda t: t[0])[1] if found else None


def make_plots(res: dict, out_dir: str) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def errs(entries):
        rate = np.array([e["rate"] if e["rate"] is not None else np.nan for e in entries])
        lo = np.array([e["ci95"][0] if e["ci95"] else np.nan for e in entries])
        hi = np.array([e["ci95"][1] if e["ci95"] else np.nan for e in entries])
        return rate, np.clip(np.vstack([rate - lo, hi - rate]), 0.0, None)  # rounding can make 0 - 0 negative

    paths = []
    # success vs throw speed (both splits when the other one is next door)
    fig, ax = plt.subplots(figsize=(6, 4))
    centres = np.array([(lo + hi) / 2 for lo, hi in SPEED_BINS])
    curves = [(res["meta"]["split"], res)]
    other = _other_split_results(out_dir, res["meta"]["split"])
    if other is not None:
        curves.append((other["meta"]["split"], other))
    for i, (split, r) in enumerate(sorted(curves, key=lambda c: c[0] != "train")):
        entries = [r["per_speed"][label] for label in speed_bin_labels()]
        rate, err = errs(entries)
        ax.errorbar(centres + (i - 0.5 * (len(curves) - 1)) * 0.12, rate, yerr=err, fmt="o-", capsize=3,
                    label=f"{split} objects")
    ax.set_xticks(centres, speed_bin_labels())
    ax.set_xlabel("launch speed (m/s)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths.append(os.path.join(out_dir, "success_vs_speed.png"))
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    # success per object
    names = list(res["per_object"])
    rate, err = errs([res["per_object"][k] for k in names])
    fig, ax = plt.subplots(figsize=(max(6, 0.45 * len(names) + 2), 4))
    ax.bar(names, np.nan_to_num(rate), yerr=err, capsize=3, color="tab:blue")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.02)
    ax.tick_params(axis="x", rotation=60)
    ax.set_title(f"{res['meta']['split']} objects, overall {_pct(rate_entry(res['successes'], res['episodes']))}")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    paths.append(os.path.join(out_dir, "success_per_object.png"))
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    # failure taxonomy: outcome shares per object, stacked, plus all objects
    counts = res["per_object_outcomes"]
    labels = ["all"] + names
    classes = ("success",) + FAILURE_CLASSES
    colours = {"success": "tab:green", "missed": "tab:gray", "ricochet": "tab:orange", "slipped": "tab:red",
               "dropped_during_hold": "tab:purple", "blowup": "black"}
    table = np.array([[sum(counts[o][c] for o in names) for c in classes]] + [[counts[o][c] for c in classes]
                                                                                 for o in names], dtype=float)
    share = table / np.maximum(table.sum(1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(max(6, 0.45 * len(labels) + 2), 4))
    bottom = np.zeros(len(labels))
    for j, c in enumerate(classes):
        ax.bar(labels, share[:, j], bottom=bottom, color=colours[c], label=c)
        bottom += share[:, j]
    ax.set_ylabel("share of episodes")
    ax.set_ylim(0, 1)
    ax.tick_params(axis="x", rotation=60)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    paths.append(os.path.join(out_dir, "failures.png"))
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def report_json(value, level: int = 0) -> str:
    """JSON of a report as json.dump(indent=1) writes it, but each list of numbers, strings or booleans on one line.

    A report lists every throw (results.json "throws", one list per field): one line per value made a 600-throw
    report 8,800 lines and the tracked results' JSONs a quarter larger (15.1 MB against 12.2), and the working tree
    travels with every GPU call (64 MiB in all). json.load reads both the same."""
    pad = " " * (level + 1)
    if isinstance(value, dict) and value:
        # keys as json writes them: a str as it is, True/None as "true"/"null", a number as its repr
        keys = [k if isinstance(k, str) else json.dumps(k) for k in value]
        items = ",\n".join(f"{pad}{json.dumps(k)}: {report_json(v, level + 1)}" for k, v in zip(keys, value.values()))
        return "{\n" + items + "\n" + " " * level + "}"
    if isinstance(value, (list, tuple)) and any(isinstance(v, (dict, list, tuple)) for v in value):
        items = ",\n".join(pad + report_json(v, level + 1) for v in value)
        return "[\n" + items + "\n" + " " * level + "]"
    return json.dumps(value)


def write_report(res: dict, out_dir: str) -> list[str]:
    """results.json, results.md and the PNG plots in out_dir; returns the paths written."""
    os.makedirs(out_dir, exist_ok=True)
    plots = make_plots(res, out_dir)
    clean = {k: v for k, v in res.items() if not k.startswith("_")}
    path_json = os.path.join(out_dir, "results.json")
    with open(path_json, "w") as f:
        f.write(report_json(clean) + "\n")
    path_md = os.path.join(out_dir, "results.md")
    write_markdown(clean, path_md)
    return [path_json, path_md] + plots


# ----------------------------------------------------------------------------------------------------------------------
# One call: evaluate a policy on an env (tests call this directly)


# the toss table's per-episode draws listed with each counted throw (results.json "throws"; pd_gains: its first entry,
# one scale for every joint)
THROW_PHYSICS = ("mode", "scale_idx", "mass_scale", "friction", "robot_mass_scale", "pd_gains", "obs_latency",
                 "act_latency")


def throw_physics(env, index: np.ndarray) -> dict[str, np.ndarray]:
    """THROW_PHYSICS of the throws launched `index`-th, from env's toss table (cfg.toss_table), as float64 arrays."""
    rows = torch.as_tensor(np.asarray(index) % env.cfg.toss_table, dtype=torch.long)
    return {key: env.toss_rows[key].detach().cpu()[rows].reshape(len(rows), -1)[:, 0].double().numpy()
            for key in THROW_PHYSICS}


def evaluate(policy, env, episodes_per_object: int = 50, bench_env=None, max_steps: int = 20000, viewer=None,
             progress: bool = True, meta: dict | None = None, warmup_episodes: int = 0) -> dict:
    """Randomised evaluation on env (plus the benchmark on bench_env, if given) -> the results dict.

    policy: callable policy(obs, env, starts) -> actions (N, A); starts[w] marks the first obs of an episode.
    env should have both curricula off (CatchEnvCfg(throw_curriculum=False, object_curriculum=False)).
    """
    if env.cfg.object_curriculum or (env.cfg.throw_curriculum and env.cfg.throw_success_threshold <= 1.0):
        print("WARNING: evaluating with a curriculum on: results are not at the full throw range / object set",
              file=sys.stderr)
    elif env.cfg.throw_curriculum:  # frozen (evaluate --throw-stage)
        print(f"note: throws of curriculum stage {env.throw_stage:g}, not the full ranges", file=sys.stderr)
    t0 = time.time()
    records, health = run_episodes(policy, env, episodes_per_object=episodes_per_object, max_steps=max_steps,
                                   viewer=viewer, progress=progress, warmup_episodes=warmup_episodes)
    res = summarise(records, env.object_names, env.cfg.object_scales, env.hold_steps)
    outcome = res["_outcome"]
    # saved in results.json too, so that every plot can be redrawn from it (make_plots(json.load(f), out_dir))
    res["per_object_outcomes"] = {
        name: {c: int(((records["object"] == i) & (outcome == c)).sum()) for c in ("success",) + FAILURE_CLASSES}
        for i, name in enumerate(env.object_names)}
    res["_records"] = records
    res["health"] = health
    if bench_env is not None:
        b_records, b_health = run_tosses(policy, bench_env, progress=progress)
        res["benchmark"] = {**benchmark_table(b_records, bench_env.object_names, bench_env.hold_steps,
                                              bench_env.num_envs),
                            "file": _rel(bench_env.cfg.toss_file or "")}
        res["health"]["benchmark_unfinished"] = sum(r["outcome"] == "unfinished" for r in res["benchmark"]["tosses"])
        for k in ("nonfinite_obs", "nonfinite_actions", "blowups"):
            res["health"][k] += b_health[k]
        for k, v in b_health["blowup_causes"].items():
            res["health"]["blowup_causes"][k] += v
    res["meta"] = {"split": env.cfg.split, "objects": list(env.object_names), "num_envs": env.num_envs,
                   "episodes_per_object": episodes_per_object, "env_steps": health["env_steps"],
                   "wall_s": time.time() - t0, "hold_steps": env.hold_steps, "throw_stage": env.throw_stage,
                   "overhand_share": env.cfg.overhand_share, "warmup_episodes": warmup_episodes,
                   "toss_table": env.cfg.toss_table, **(meta or {})}
    if env.cfg.toss_table:  # each counted throw by its row, so that two policies' reports pair throw by throw
        order = np.argsort(records["toss_index"], kind="stable")
        index = records["toss_index"][order]
        res["throws"] = {"index": index.tolist(),
                         "object": records["object"][order].astype(int).tolist(),
                         "speed": np.round(records["speed"][order].astype(float), 4).tolist(),
                         # the flight time to the target (s) and the palm's distance from it at launch (m): what the
                         # arm had to do in how long (docs/throws_by_physics.py --by flight reach)
                         "flight": np.round(records["flight"][order].astype(float), 4).tolist(),
                         "reach": np.round(records["reach"][order].astype(float), 4).tolist(),
                         "success": records["success"][order].astype(bool).tolist(),
                         "outcome": [str(c) for c in outcome[order]]}
        # and the episode's randomised physics from its row, so that success can be split by any of them (the
        # table lives on the env's device and is drawn from its generator: a CPU build does not reproduce a GPU's)
        for key, values in throw_physics(env, index).items():
            res["throws"][key] = np.round(values, 4).tolist()
    return res


def _rel(path: str) -> str:
    path = os.path.abspath(path)
    return os.path.relpath(path, ROOT) if path.startswith(ROOT + os.sep) else path


def self_test(res: dict) -> list[str]:
    """--test: what must hold for any policy; returns the problems found."""
    problems = []
    h = res["health"]
    for k in ("nonfinite_obs", "nonfinite_actions", "unfinished", "benchmark_unfinished"):
        if h.get(k, 0):
            problems.append(f"{k} = {h[k]}")
    n = res["episodes"]
    for table in ("per_object", "per_speed", "per_scale", "per_mode", "per_world_episode"):
        if sum(e["episodes"] for e in res[table].values()) != n:
            problems.append(f"{table} episodes do not add up to {n}")
    if sum(res["failures"][c]["count"] for c in FAILURE_CLASSES) != res["failures"]["total"]:
        problems.append("failure classes do not add up to the failures")
    per_object = [e["episodes"] for e in res["per_object"].values()]
    if min(per_object) < res["meta"]["episodes_per_object"]:
        problems.append(f"some object has fewer than {res['meta']['episodes_per_object']} episodes: {per_object}")
    return problems


# ----------------------------------------------------------------------------------------------------------------------
# Video: a side view of a few worlds, outcome written on every clip


@torch.no_grad()
def record_video(policy, env, path: str, worlds: int = 4, episodes: int = 2, size=(160, 120),
                 every: int = 2) -> str:
    """Film `worlds` worlds for `episodes` episodes each with a SensorCamera 1.6 m to the side of the reach box;
    clips one after another, each labelled with its object, speed and outcome. MP4 when imageio can find ffmpeg,
    else a GIF next to `path`. Returns the path written."""
    import warp as wp
    from newton.sensors import SensorCamera

    W, H = int(size[0]), int(size[1])
    worlds = min(worlds, env.num_envs)
    model = env.scene.model
    cam = SensorCamera(model, load_textures=False,
                       default_clear_data=SensorCamera.ClearData(clear_color=0xFFEBD7C8))  # RGBA (200, 215, 235)
    cam.create_default_light(enable_shadows=False)
    rays = SensorCamera.compute_camera_rays_pinhole(W, H, camera_fov=math.radians(50.0), device=model.device)
    color = cam.allocate_image_color(worlds, W, H)
    pose = look_at_transform((0.55, -1.6, 0.65), (0.45, 0.0, 0.45))  # 1.6 m to the side of the reach box
    transforms = wp.array([pose] * worlds, dtype=wp.transformf, device=model.device)
    world_ids = wp.array(np.arange(worlds, dtype=np.int32), dtype=wp.int32, device=model.device)

    def render() -> np.ndarray:
        # on the stream torch works on, which env.step() left after the physics: Warp's own would not wait for it
        with torch_stream(env.device):
            model.bvh_refit_shapes(env.physics.state_0)
            cam.update(env.physics.state_0, transforms, rays, color_image=color, world_indices=world_ids)
            return color.numpy().view(np.uint8).reshape(worlds, H, W, 4)[..., :3].copy()

    # every world of env (not only the filmed ones) writes a record per episode; the buffers grow in sync(), called
    # each step because this loop reads per-world flags to the host each step anyway
    tracker = EpisodeTracker(env, capacity=env.num_envs)
    obs = env.reset()
    tracker.start()
    starts = torch.ones(env.num_envs, dtype=torch.bool, device=env.device)
    clips: list[list[np.ndarray]] = [[] for _ in range(worlds)]
    frames, finished = [], [0] * worlds
    for step in range(episodes * (env.max_episode_steps + env.cfg.refresh_every) + 2 * env.cfg.refresh_every):
        waiting_before = env.waiting[:worlds].tolist()
        tracker.sync(1)
        actions = policy(obs, env, starts)
        obs, _, done, info = env.step(actions)
        tracker.observe(obs, actions, done, info)
        starts = done.clone()
        d = done[:worlds].tolist()
        if any(not d[w] and not waiting_before[w] and finished[w] < episodes for w in range(worlds)) and \
                step % every == 0:
            img = render()
            for w in range(worlds):
                if not d[w] and not waiting_before[w] and finished[w] < episodes:
                    clips[w].append(img[w])
        for w in range(worlds):
            if d[w] and finished[w] < episodes:
                if clips[w]:
                    outcome = _clip_outcome(tracker, env, info, w)
                    label = (f"world {w} ep {finished[w] + 1}: {env.object_names[int(info['object'][w])]} "
                             f"x{float(info['scale'][w]):g}")
                    frames += [_label(f, label, outcome) for f in clips[w]]
                finished[w] += 1
                clips[w] = []
        if min(finished) >= episodes:
            break
    if not frames:
        raise RuntimeError("record_video: no frames were filmed")
    fps = 1.0 / (env.control_dt * every)
    return _write_frames(frames, path, fps)


def _clip_outcome(tracker: EpisodeTracker, env, info: dict, w: int) -> str:
    """Outcome of world w's episode that just ended, from the tracker's last record of it."""
    n = int(tracker.count.item())
    rows = (tracker.buf["world"][:n] == w).nonzero()
    if len(rows) == 0:
        return "success" if bool(info["success"][w]) else "failed"
    rec = {k: b[rows[-1]].cpu().numpy() for k, b in tracker.buf.items()}
    return f"{classify(rec, env.hold_steps)[0]}  {float(rec['speed'][0]):.1f} m/s"


def _label(frame: np.ndarray, text: str, outcome: str) -> np.ndarray:
    from PIL import Image, ImageDraw
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    ok = outcome.startswith("success")
    draw.rectangle([0, 0, img.width, 11], fill=(0, 0, 0))
    draw.text((2, 0), text, fill=(255, 255, 255))
    draw.rectangle([0, img.height - 12, img.width, img.height], fill=(0, 110, 0) if ok else (150, 0, 0))
    draw.text((2, img.height - 12), outcome.upper(), fill=(255, 255, 255))
    return np.asarray(img)


def _write_frames(frames: list[np.ndarray], path: str, fps: float) -> str:
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    if path.lower().endswith(".mp4"):
        try:
            import imageio.v2 as imageio
            with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=8) as w:
                for f in frames:
                    w.append_data(f)
            return path
        except Exception as e:  # no ffmpeg backend (imageio-ffmpeg) or no binary: fall back to a GIF
            print(f"note: no MP4 writer ({type(e).__name__}: {str(e).splitlines()[0][:80]}); writing a GIF",
                  file=sys.stderr)
            if os.path.exists(path) and os.path.getsize(path) == 0:
                os.remove(path)
            path = os.path.splitext(path)[0] + ".gif"
    from PIL import Image
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0)
    return path


def torch_stream(device):
    """Warp work ordered after the torch stream of `device` (a no-op on the CPU)."""
    import contextlib
    import warp as wp
    if torch.device(device).type != "cuda":
        return contextlib.nullcontext()
    return wp.ScopedStream(wp.stream_from_torch(torch.cuda.current_stream(torch.device(device))))


def look_at_transform(pos, target):
    """Newton camera pose (looks along local -z, +y up) at pos looking at target, z up."""
    import warp as wp
    pos, target = np.asarray(pos, float), np.asarray(target, float)
    fwd = (target - pos) / np.linalg.norm(target - pos)
    right = np.cross(fwd, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rot = np.stack([right, up, -fwd], axis=1)  # columns: camera x, y, z in the world frame
    return wp.transformf(wp.vec3f(*pos), wp.quat_from_matrix(wp.mat33(*rot.flatten().tolist())))


# ----------------------------------------------------------------------------------------------------------------------
# Command line


def device_name(device: str) -> str:
    if device.startswith("cuda"):
        return torch.cuda.get_device_name(torch.device(device))
    return f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def make_env_cfg(args: EvalArgs, split: str, toss_file: str | None = None, policy=None):
    """The evaluation's CatchEnvCfg: the paper's randomisation, curricula off (full throw ranges, every object),
    plus what the policy's inputs need (the student's depth camera)."""
    from env import CatchEnvCfg
    kw = dict(split=split, throw_curriculum=False, object_curriculum=False, seed=args.seed, toss_file=toss_file,
              object_order="cycle")
    if args.throw_stage < 1.0 and toss_file is None:  # the curriculum's ranges at that stage, its gate out of reach
        kw.update(throw_curriculum=True, throw_stage_start=args.throw_stage, throw_success_threshold=2.0)
    if args.overhand_share is not None and toss_file is None:  # the benchmark tosses carry their own modes
        kw["overhand_share"] = args.overhand_share
    if args.manifest and toss_file is None:  # the benchmark tosses name the project's objects: its own manifest
        kw["manifest"] = args.manifest
    if args.paired_tosses and toss_file is None:  # rows for every counted throw (30: both splits' objects) and the
        kw["toss_table"] = 30 * args.episodes_per_object + args.num_envs * (args.warmup_episodes + 2)  # rest
    if hasattr(policy, "env_overrides"):
        kw.update(policy.env_overrides())
    if args.detect_supersample is not None:
        kw["detect_supersample"] = args.detect_supersample
    kw.update(parse_env_set(args.env_set))
    return CatchEnvCfg(**kw)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = config_from_args(EvalArgs, argv, description=__doc__.split("\n")[0])
    if args.replay:
        import viewer
        viewer.replay(args.replay, host=args.host, port=args.port)
        return 0
    if args.policy not in POLICY_LOADERS:
        print(f"error: --policy must be one of {sorted(POLICY_LOADERS)}, got {args.policy!r}", file=sys.stderr)
        return 2
    if args.warmup_episodes < 0:
        print(f"error: --warmup-episodes must be >= 0, got {args.warmup_episodes!r}", file=sys.stderr)
        return 2
    if not args.action_noise >= 0.0:
        print(f"error: --action-noise must be >= 0 (a std, action units), got {args.action_noise!r}", file=sys.stderr)
        return 2
    if args.detect_supersample is not None and (args.detect_supersample < 1 or args.detect_supersample % 2 == 0
                                                 or args.policy != "student"):
        print(f"error: --detect-supersample must be odd (1, 3, ...) and is for --policy student (its object "
              f"detection), got {args.detect_supersample!r} with --policy {args.policy}", file=sys.stderr)
        return 2
    if args.close_on_arrival is not None and not (args.close_on_arrival > 0 and args.policy in ("teacher", "student")):
        print(f"error: --close-on-arrival is a distance in m (> 0) for --policy teacher or student (--policy scripted "
              f"closes on the arrival alone), got {args.close_on_arrival!r} with --policy {args.policy}", file=sys.stderr)
        return 2
    for flag, value in (("--throw-stage", args.throw_stage), ("--overhand-share", args.overhand_share)):
        if value is not None and not 0.0 <= value <= 1.0:
            print(f"error: {flag} must be in [0, 1], got {value!r}", file=sys.stderr)
            return 2
    if args.paired_tosses and args.throw_stage < 1.0:
        print("error: --paired-tosses draws the throws once, at the full ranges; --throw-stage moves them",
              file=sys.stderr)
        return 2
    device = args.device or ("cuda:0" if torch.cuda.is_available() else "cpu")
    split = "novel" if args.novel else "train"
    out_dir = args.out or os.path.join("results", split)
    seed_everything(args.seed)
    try:  # before the (slow) env build: a missing or broken checkpoint fails at once
        policy = POLICY_LOADERS[args.policy](args.checkpoint, device)
    except CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:  # --env-set's fields checked on the evaluation's own config (the checkpoint's settings under them), at once
        make_env_cfg(args, split, policy=policy).validate()
    except (ValueError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    bench_tosses = args.bench_tosses
    if bench_tosses and not os.path.isfile(bench_tosses) and os.path.isfile(os.path.join(ROOT, bench_tosses)):
        bench_tosses = os.path.join(ROOT, bench_tosses)  # relative to the repository, run from elsewhere
    if bench_tosses and not os.path.isfile(bench_tosses):
        print(f"error: benchmark toss file {bench_tosses!r} not found (--bench-tosses none skips the benchmark)",
              file=sys.stderr)
        return 2

    from env import CatchEnv
    env = bench_env = None
    if args.video_only:
        if not args.video or not bench_tosses:
            print("error: --video-only films the benchmark tosses: pass --video FILE and keep --bench-tosses",
                  file=sys.stderr)
            return 2
        film_cfg = make_env_cfg(args, "train", toss_file=bench_tosses, policy=policy)
        if args.manifest:  # a user's own toss file for their own objects
            film_cfg = dataclasses.replace(film_cfg, manifest=args.manifest)
        env = CatchEnv(args.video_worlds, device, film_cfg)
    else:
        env = CatchEnv(args.num_envs, device, make_env_cfg(args, split, policy=policy))
        if bench_tosses:
            with open(bench_tosses) as f:
                count = len(json.load(f)["tosses"])
            # the benchmark tosses are the training objects': they run on them whatever --novel / --manifest say
            bench_env = CatchEnv(count, device, make_env_cfg(args, "train", toss_file=bench_tosses, policy=policy))
    try:
        for e in (env, bench_env):
            if e is not None:
                policy.check_env(e)
    except CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.action_noise > 0:
        policy = NoisyPolicy(policy, args.action_noise, args.seed)
    if args.close_on_arrival is not None:  # outermost: the closed hand is not noised
        policy = ClosingHand(policy, args.close_on_arrival)
    if args.video_only:
        print("wrote " + record_video(policy, env, args.video, args.video_worlds, args.video_episodes,
                                      tuple(args.video_size)))
        return 0
    live = None
    if args.view or args.record:
        import viewer
        live = viewer.Viewer(env, host=args.host, port=args.port, worlds=args.view_worlds, serve=args.view,
                             record=args.record)
    meta = {"command": shlex.join(["python", "evaluate.py"] + argv), "device": device,
            "device_name": device_name(device), "date": datetime.datetime.now().isoformat(timespec="seconds"),
            "git_commit": _git_commit(), "checkpoint": policy.path,
            "checkpoint_update": getattr(policy, "update", None), "policy": args.policy, "seed": args.seed,
            "manifest": args.manifest or "assets/objects/manifest.json", "action_noise": args.action_noise,
            "detect_supersample": env.cfg.detect_supersample, "env_set": list(args.env_set),
            "close_on_arrival": args.close_on_arrival}
    try:
        res = evaluate(policy, env, args.episodes_per_object, bench_env=bench_env, max_steps=args.max_steps,
                       viewer=live, meta=meta, warmup_episodes=args.warmup_episodes)
    finally:
        if live is not None:
            live.close()
    paths = write_report(res, out_dir)
    if args.video:
        paths.append(record_video(policy, env, args.video, args.video_worlds, args.video_episodes,
                                  tuple(args.video_size)))
    line = f"success {_pct(rate_entry(res['successes'], res['episodes']))} over {res['episodes']} episodes"
    if "benchmark" in res:
        line += f"; benchmark {res['benchmark']['successes']}/{res['benchmark']['episodes']}"
    print(line)
    print("wrote " + ", ".join(paths))
    if args.test:
        problems = self_test(res)
        if problems:
            print("TEST FAILED: " + "; ".join(problems), file=sys.stderr)
            return 1
        print("test: ok")
    return 0


def _git_commit() -> str:
    import subprocess
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=ROOT)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


if __name__ == "__main__":
    sys.exit(main())
