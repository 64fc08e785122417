"""Depth-only student distilled from the frozen teacher with DAgger (phase 2 of the paper).

Run (GPU machine; loads the committed teacher by default):
    python train_student.py --name student_v1
    python train_student.py --resume runs/student_v1/checkpoint.pt --max-minutes 19
Export the student (and the teacher) policy step to ONNX:
    python train_student.py --checkpoint runs/student_v1/checkpoint.pt --export-onnx student.onnx
(a student trained with --proprio-object detect reads the detection as its proprio's last 4 entries: the object's
position in m, robot base frame, and a seen flag, which the caller computes as CatchEnv.detect_object does; with
detect_vel 4 more follow, the velocity and its share of seen frames, as CatchEnv.track_object fits them)
CPU smoke run (a few worlds, with a warning):
    python train_student.py --max-updates 2 --teacher runs/<teacher run>/checkpoint.pt
Several GPUs of one host (num_envs per process; gradients, the proprio normaliser and logged statistics averaged over
ranks; rank 0 alone logs and checkpoints):
    torchrun --nproc_per_node=4 train_student.py --name student_4gpu

The worlds are stepped with the STUDENT's actions (DAgger: the student visits its own states); every step is labelled
with the frozen teacher's action, computed from the privileged observations of the same worlds. Loss: action
imitation, each dimension weighted by 1 / sigma_teacher^2 (DextrAH), plus aux_coef x the squared error of the
student's estimate of the object's position relative to the palm (DextrAH uses x10), and with --image-aux-coef C,
C x the error of a head on the image features alone placing the object where each frame saw it; truncated BPTT over
stored sequences. The student sees only obs["depth"] (the camera behind the robot) and obs["proprio"]; curricula are
frozen at the teacher's final stage. With --proprio-object detect the proprio also carries where each depth frame
puts the object (the centroid of its pixels, back-projected): the committed student's recipe is
    python train_student.py --image-aux-coef 10 --net.image-aux-hidden 128 --proprio-object detect
With --teacher-drive-prob B (DAgger's beta, untried on a GPU) a share B of the episodes is driven by the teacher's
actions instead, so the student also learns in the states of the teacher's approach, which its own arm never reaches.

PPO fine-tuning (issue 5, off by default): with --ppo-coef C > 0, once the start criterion holds (--ppo-start-update
updates done and, if given, the imitation loss's running mean at most --ppo-start-imitation), the loss becomes
imitation + aux + C x the clipped PPO surrogate of the student's own sampled actions. Its advantages come from GAE
over the stored rewards with a trainable copy of the teacher's critic (privileged obs, which the student's worlds have
anyway; the student's actor still reads depth + proprio only). The critic learns from the first update on, with its own
Adam, so its values are the student's by the time the surrogate joins. A converged DAgger run can be resumed with
--ppo-coef C (its critic is then the teacher's fresh copy, learning from that update on: raise --ppo-start-update
past the checkpoint's update count to let it adapt before the surrogate joins).

Outputs in runs/<name>/: checkpoint.pt, progress.csv, TensorBoard events, config.json.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import sys
import time
import typing
from dataclasses import dataclass, field

import torch
import torch.nn as nn

from models import (shutdown_distributed, STUDENT_FORMAT, ActorCritic, CheckpointError, PolicyStep, StudentNetCfg, StudentPolicy,
                    all_reduce_grads_, all_reduce_mean_, all_reduce_sum_, broadcast_module_, broadcast_object,
                    capture_rng_state, config_from_args, dataclass_from_dict, gaussian_log_prob, init_distributed, load_policy, is_main, load_checkpoint,
                    load_state_checked, reset_hidden, restore_rng_state, run_dir_for, save_checkpoint,
                    warn_if_budget_spent)
from env import CatchEnvCfg
from train_teacher import CsvLog, TeacherCfg, clipped_surrogate, clipped_value_loss, compute_gae

CHECKPOINT_FORMAT = STUDENT_FORMAT
# StudentCfg.aux_target -> the observation its truth, the object minus the palm (CatchEnv.obs_fields), is read from
AUX_TRUTH_OBS = {"observed": "policy", "now": "critic"}
# decay per update of the imitation loss's running mean that --ppo-start-imitation is compared with (~10 updates)
IMITATION_EMA_DECAY = 0.9


@dataclass
class StudentCfg:
    name: str = ""  # run directory under log_dir; "" -> student_<YYYYmmdd-HHMMSS>
    log_dir: str = "runs"
    seed: int = 0  # torchrun rank r uses seed + r (env and action noise)
    device: str | None = None  # None -> cuda:0 when available, else cpu with a warning; torchrun: cuda:LOCAL_RANK
    teacher: str = "checkpoints/teacher.pt"  # the frozen teacher (a train_teacher.py checkpoint)
    resume: str | None = None  # continue a student run: counters, optimiser, RNG
    checkpoint: str | None = None  # with --export-onnx: the student checkpoint to export
    export_onnx: str | None = None  # write the student policy step (and <name>_teacher.onnx) to ONNX, then exit
    max_minutes: float | None = 30.0  # wall-clock budget of the whole run, resumed time included
    max_updates: int | None = None
    num_envs: int | None = None  # per process; None -> 4096 on CUDA, 4 on CPU; DextrAH uses 256 per GPU at 320x240
    horizon: int = 32  # steps per world per update
    stagger_first_throws: bool = True  # spread the worlds' first throws over one episode at a start or resume
    #   (env.reset(stagger), as train_teacher.py does): a held-back world's GRU states stay zero until its normal wait
    seq_len: int = 16  # TBPTT length in steps; rsl_rl distillation gradient_length 15
    epochs: int = 1  # passes over each rollout (DAgger: fresh on-policy data every update)
    num_minibatches: int | None = None  # None -> 4 on CUDA, 1 on CPU
    lr: float = 1e-3  # Adam; DextrAH peak 1e-3, rsl_rl distillation 1e-3
    lr_warmup_updates: int = 20  # linear warm-up from lr/100 (DextrAH warms up from 1e-5)
    aux_coef: float = 10.0  # weight of the object-position loss; DextrAH aux_coeff 10
    # the object-position loss's truth, the object minus the palm (m): "observed", as the teacher observes it
    # (obs["policy"]: as old as the depth frame and proprio beside it, with the env's 1 cm object-position noise);
    # "now", noise-free and undelayed (obs["critic"]), which asks the student to extrapolate over the ~190 ms
    # latency from images alone (docs/benchmarks.md, "The aux head's truth, as old as its frames")
    aux_target: str = "observed"
    # m; > 0 weights each step of the object-position loss by 1 / (|object - palm| + this), normalised to a mean of 1:
    # near the palm, where centimetres decide a catch, the squared errors are small and far ones (0.2-0.5 m) would
    # outweigh them (docs/benchmarks.md, "The third student": its head does not resolve the object near the hand).
    # 0: the plain mean squared error
    aux_near_scale: float = 0.0
    # weight of a second object-position loss, on a head that reads the image features alone (StudentNetCfg.image_aux,
    # switched on by this): the object's position (m, robot base frame) when the frame was taken, from obs["policy"]
    # (as old as the frame, 1 cm noise), over the frames taken with the object in flight or in the hand. The aux loss
    # above goes through the GRU, which can meet it from the proprio and time alone; this one makes the encoder itself
    # find the object. 0: no such head (docs/benchmarks.md, "An image head")
    image_aux_coef: float = 0.0
    std_weighted: bool = True  # weight imitation by 1/sigma_teacher^2 (DextrAH); False: plain MSE (rsl_rl)
    # imitate the teacher's action as the env applies it, clamped to [-1, 1]: its action means are unbounded, and
    # under the update-1448 teacher a fifth of the arm's and two fifths of the hand's lie outside, where a student
    # already at the bound was still charged for the difference: ~40% of the (1/sigma^2-weighted) imitation loss of the
    # thirty-sixth session's students was such (docs/benchmarks.md, "Two students of the update-1448 teacher").
    # Off by default since the thirty-ninth session: the one student trained with it (and with action_std 0.2)
    # caught 11.2% against the committed student's 17.3% (docs/benchmarks.md, "Clamped labels and less noise made a
    # worse student"). False: the raw means, the committed student's recipe
    label_clamp: bool = False
    action_noise: bool = True  # act with the student's own Gaussian noise (exploration around its mean)
    # DAgger's mixture policy (Ross et al. 2011, beta): each episode, a world is driven by the teacher's action (its
    # label, plus the same exploration noise) with this probability, drawn when the episode starts; it falls linearly
    # to 0 over teacher_drive_updates updates (0: constant). The student steps along (its memory follows the episode)
    # and learns from every step, so it also sees the states of the teacher's approach and of a held object, which
    # its own arm never reaches (with the teacher's arm the committed student's own hand catches 49.5% in its
    # training env, against 33.9% with its own: docs/benchmarks.md, "The object's position from the depth frame").
    # Episodes the teacher drove are left out of the logged success_rate. 0: pure DAgger, every world the student's.
    # Not with ppo_coef > 0
    teacher_drive_prob: float = 0.0
    teacher_drive_updates: int = 0
    # sigma of that noise (action units), overriding exp(student.log_std): the log std is untrained without the PPO
    # term and stays at StudentNetCfg.init_log_std (-1: sigma 0.37, two to three times the teacher's 0.11-0.19 on the
    # arm), and a resumed student keeps its saved one; this sets it for any run (rsl_rl's distillation acts with 0.1).
    # None: the network's own. Not with ppo_coef > 0 (the surrogate's log-probs are the network's)
    action_std: float | None = None
    max_grad_norm: float = 1.0  # global gradient-norm clip, of the student and (separately) of the critic
    # --- PPO fine-tuning on top of the imitation (issue 5): everything below is unused while ppo_coef is 0 ---
    ppo_coef: float = 0.0  # weight of the clipped PPO surrogate added to the imitation loss; 0 = pure DAgger
    # imitation-only updates before the surrogate may join; once on, it stays on (saved in the checkpoint). 50 is a
    # guess (2.5x the lr warm-up); the GPU students' catches rose until about update 400-500 (docs/benchmarks.md,
    # "Two students of the update-1448 teacher"), so a run resumed from a converged one may start it at once
    ppo_start_update: int = 50
    # and the surrogate waits until the imitation loss's running mean (decay 0.9 per update) is at most this (units
    # of loss/imitation); None: the update count alone decides
    ppo_start_imitation: float | None = None
    clip: float = 0.2  # PPO ratio clip epsilon; TeacherCfg.clip (rl_games e_clip 0.2)
    # discount per control step; None -> the teacher run's, the discount the copied critic learned (TeacherCfg 0.99)
    gamma: float | None = None
    lam: float = 0.95  # GAE lambda; TeacherCfg.lam (rl_games tau 0.95)
    # env reward x this before GAE; None -> the teacher run's, the copied critic's value units (TeacherCfg 0.01,
    # rl_games LEAP_Hand_Sim)
    reward_scale: float | None = None
    value_clip: float | None = 0.2  # clip of the value change in normalised units; TeacherCfg.value_clip; None: off
    critic_lr: float = 5e-4  # Adam lr of the critic (its own optimiser, no warm-up: it starts trained); TeacherCfg.lr
    # what the student's proprio also carries about the object (CatchEnvCfg.proprio_object): "detect", the centroid
    # of the object's pixels in each depth frame (where a self-filter and background subtraction put it);
    # "detect_vel", that and its velocity fitted through the last detect_vel_frames detections; "oracle" and
    # "oracle_vel", the teacher's noisy object position (and velocity): diagnoses, the student with perfect
    # localisation; "none"
    proprio_object: str = "none"
    detect_vel_frames: int = 8  # control steps of detections the "detect_vel" fit spans (CatchEnvCfg.detect_vel_frames)
    detect_supersample: int = 1  # the detection's render, times the image's size per side (CatchEnvCfg.detect_supersample)
    depth_width: int = 64  # px (CatchEnvCfg.depth_width)
    depth_height: int = 64  # px
    # m, the point the camera behind the robot looks at (CatchEnvCfg.depth_camera_target: level by default); a resumed
    # run must keep its own (students saved before 2026-12-14 were trained with scene.CAMERA_TARGET_FIRST)
    depth_camera_target: tuple[float, float, float] = CatchEnvCfg.depth_camera_target
    checkpoint_every: int = 25  # updates
    net: StudentNetCfg = field(default_factory=StudentNetCfg)
    # what a saved run that lacks a field used (dataclass_from_dict fills them in): students saved before the camera
    # was levelled (2026-12-14) keep the aim they were trained with, the env's rule; students saved before the
    # observed aux truth (2026-12-18) keep the present one, and those saved before the clamped labels (2026-12-21)
    # the raw ones
    PREDATED: typing.ClassVar[dict] = {"depth_camera_target": CatchEnvCfg.PREDATED["depth_camera_target"],
                                       "aux_target": "now", "label_clamp": False}


def resolve(cfg: StudentCfg) -> StudentCfg:
    if cfg.device is None:
        cfg = dataclasses.replace(cfg, device="cuda:0" if torch.cuda.is_available() else "cpu")
    gpu = cfg.device.startswith("cuda")
    if not gpu and (cfg.num_envs is None or cfg.num_minibatches is None):
        print("WARNING: no CUDA device: distilling on the CPU with 4 worlds (smoke test, not results)", file=sys.stderr)
    cfg = dataclasses.replace(cfg, num_envs=cfg.num_envs or (4096 if gpu else 4),
                              num_minibatches=cfg.num_minibatches or (4 if gpu else 1))
    if cfg.horizon % cfg.seq_len or cfg.num_envs % cfg.num_minibatches:
        raise ValueError("seq_len must divide horizon and num_minibatches must divide num_envs")
    if cfg.ppo_coef < 0:
        raise ValueError(f"ppo_coef must be >= 0, got {cfg.ppo_coef}")
    if cfg.aux_target not in AUX_TRUTH_OBS:
        raise ValueError(f"aux_target must be one of {tuple(AUX_TRUTH_OBS)}, got {cfg.aux_target!r}")
    if cfg.aux_near_scale < 0:
        raise ValueError(f"aux_near_scale must be >= 0 (m), got {cfg.aux_near_scale}")
    if cfg.image_aux_coef < 0:
        raise ValueError(f"image_aux_coef must be >= 0, got {cfg.image_aux_coef}")
    if cfg.image_aux_coef > 0 and not cfg.net.image_aux:
        cfg = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, image_aux=True))
    if not 0.0 <= cfg.teacher_drive_prob <= 1.0 or cfg.teacher_drive_updates < 0:
        raise ValueError(f"teacher_drive_prob must be in [0, 1] and teacher_drive_updates >= 0, got "
                         f"{cfg.teacher_drive_prob} and {cfg.teacher_drive_updates}")
    if cfg.teacher_drive_prob > 0 and cfg.ppo_coef > 0:
        raise ValueError("teacher_drive_prob is for pure DAgger: the PPO surrogate is over the student's own actions")
    if cfg.ppo_coef > 0 and not cfg.action_noise:
        raise ValueError("ppo_coef > 0 needs action_noise: the PPO surrogate is over the student's sampled actions")
    if cfg.action_std is not None and (cfg.action_std <= 0 or cfg.ppo_coef > 0):
        raise ValueError(f"action_std must be > 0 (action_noise False acts with the mean) and is not for ppo_coef > 0 "
                         f"(its log-probs are under the network's own sigma), got {cfg.action_std}")
    return cfg


def fill_from_teacher(cfg: StudentCfg, teacher_payload: dict | None) -> StudentCfg:
    """gamma and reward_scale left None take the teacher run's values (TeacherCfg defaults where its checkpoint has
    no config): the copied critic predicts discounted returns in those units."""
    saved = (teacher_payload or {}).get("config", {})
    return dataclasses.replace(cfg, **{k: float(saved.get(k, getattr(TeacherCfg, k)))
                                       for k in ("gamma", "reward_scale") if getattr(cfg, k) is None})


def load_teacher(path: str, device: str) -> tuple[ActorCritic, dict]:
    """The frozen teacher and its checkpoint (for the curriculum state). Raises CheckpointError."""
    teacher, payload = load_policy(path, device, "teacher")
    if "env" not in payload:
        raise CheckpointError(f"teacher checkpoint {path!r} lacks its env (curriculum) state")
    teacher.eval().requires_grad_(False)
    return teacher, payload


class StudentCritic(nn.Module):
    """A trainable copy of the teacher's critic (its obs -> RNN -> MLP -> V), the value function of the PPO term.

    It reads the teacher's critic observations (obs["critic"]: noise-free state, which the env computes for the
    student's worlds too); the student's actor never sees it. Its obs normalisers stay frozen at the teacher's
    statistics (the copied weights were trained on inputs normalised by them); its value normaliser follows the
    student's returns, as the teacher's followed the teacher's. Hidden state explicit, (S, B, H) as RecurrentTrunk.
    """

    def __init__(self, teacher: ActorCritic):
        super().__init__()
        self.keys = tuple(teacher.critic_keys)
        self.obs_normalizers = copy.deepcopy(nn.ModuleDict({k: m for k, m in teacher.obs_normalizers.items()
                                                            if k in self.keys}))
        # the frozen teacher's copy, trainable again; and in training mode (the teacher is in eval mode, and cuDNN's
        # RNN backward refuses an eval-mode RNN: the first GPU run of the PPO term died at its first update)
        self.trunk = copy.deepcopy(teacher.critic).requires_grad_(True).train()
        self.value_head = copy.deepcopy(teacher.value_head).requires_grad_(True)
        self.value_normalizer = copy.deepcopy(teacher.value_normalizer)  # None when the teacher had none

    def initial_hidden(self, batch_size: int, device: torch.device | str | None = None) -> torch.Tensor:
        return self.trunk.initial_state(batch_size, device)

    def _inputs(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: self.obs_normalizers[k](obs[k]) if k in self.obs_normalizers else obs[k] for k in self.keys}

    def normalize_value(self, v: torch.Tensor) -> torch.Tensor:
        """Reward units -> the value head's units (ActorCritic.normalize_value)."""
        return self.value_normalizer.normalize(v) if self.value_normalizer is not None else v

    def value(self, obs: dict[str, torch.Tensor], hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step for B worlds -> (V (B,) in scaled reward units, new hidden). hidden reset by the caller."""
        feat, hidden = self.trunk.step(self._inputs(obs), hidden)
        v = self.value_head(feat)
        return (self.value_normalizer.denormalize(v) if self.value_normalizer is not None else v).squeeze(-1), hidden

    def sequence(self, obs_seq: dict[str, torch.Tensor], hidden0: torch.Tensor,
                 episode_starts: torch.Tensor) -> torch.Tensor:
        """(T, B, ...) sequences with gradients -> V (T, B) in the value head's (normalised) units."""
        return self.value_head(self.trunk.sequence(self._inputs(obs_seq), hidden0, episode_starts)).squeeze(-1)


def teacher_drive_prob(cfg: StudentCfg, counters: dict) -> float:
    """The probability an episode starting in the next rollout is the teacher's to drive: teacher_drive_prob,
    falling linearly to 0 at update teacher_drive_updates (constant if that is 0)."""
    if cfg.teacher_drive_updates == 0:
        return cfg.teacher_drive_prob
    return cfg.teacher_drive_prob * max(0.0, 1.0 - counters["update"] / cfg.teacher_drive_updates)


def student_lr(cfg: StudentCfg, counters: dict) -> float:
    """The student's Adam lr for the next update: a linear warm-up from lr/100 over lr_warmup_updates, counted from
    where its Adam started afresh, the run's start or a resume from a slimmed checkpoint (SLIM_DROPS): a fresh Adam's
    first steps move every weight by about the lr whatever its gradient's noise. (The imitation loss still jumps at a
    resume's first updates, 2.08 to 3.0 at lr/100 in the forty-fourth session: those rollouts begin at the env's
    reset, and the jump is theirs, not the optimiser's.)"""
    warmed = counters["update"] - counters["lr_warmup_from"]
    return cfg.lr * min(1.0, 0.01 + warmed / max(1, cfg.lr_warmup_updates))


def ppo_should_start(cfg: StudentCfg, counters: dict) -> bool:
    """Whether the next update adds the PPO term: after ppo_start_update updates and, if ppo_start_imitation is
    set, once the imitation loss's running mean has come down to it. Latched: once on (counters["ppo_started_at"]
    set), on for the rest of the run."""
    if cfg.ppo_coef <= 0:
        return False
    if counters["ppo_started_at"] is not None:
        return True
    ema = counters["imitation_ema"]
    converged = cfg.ppo_start_imitation is None or (ema is not None and ema <= cfg.ppo_start_imitation)
    return counters["update"] >= cfg.ppo_start_update and converged


def make_env(cfg: StudentCfg, teacher_payload: dict, rank: int = 0):
    """The teacher's env settings (its run's --env.<field> choices), depth on, curricula frozen where the teacher
    ended them."""
    from env import CatchEnv
    saved = teacher_payload.get("config", {}).get("env")
    base = dataclass_from_dict(CatchEnvCfg, saved or {})  # CatchEnvCfg.PREDATED: no saved cfg predates all
    env_cfg = dataclasses.replace(base, depth=True, depth_width=cfg.depth_width, depth_height=cfg.depth_height,
                                  depth_camera_target=tuple(cfg.depth_camera_target),  # the student's, not the teacher's
                                  proprio_object=cfg.proprio_object, detect_vel_frames=cfg.detect_vel_frames,
                                  detect_supersample=cfg.detect_supersample, throw_curriculum=False,
                                  object_curriculum=False, toss_file=None, seed=cfg.seed + rank)
    env = CatchEnv(cfg.num_envs, cfg.device, env_cfg)
    env.load_state_dict(teacher_payload["env"])  # stages as the teacher left them; they no longer move
    if rank > 0:  # the teacher's env RNG came with the state: other ranks draw tosses of their own
        env.gen.manual_seed(cfg.seed + rank)
    return env


CURRICULUM_KEYS = ("throw_stage", "objects_unlocked", "success_ema", "stage_episodes")  # of CatchEnv.state_dict()


def freeze_curricula_at_teacher(env, teacher_env_state: dict, verbose: bool = True) -> None:
    """After a resume: the curricula back at the teacher's stages, the student's toss RNG and counters kept. A student
    saved with one teacher and resumed with a newer one (checkpoints/teacher.pt replaced) then trains on the throws
    and objects the new teacher reached, not on the old teacher's stages saved with the student."""
    state = env.state_dict()
    saved = {k: state[k] for k in CURRICULUM_KEYS}
    state.update({k: teacher_env_state[k] for k in CURRICULUM_KEYS if k in teacher_env_state})
    env.load_state_dict(state)
    now = env.state_dict()  # (as loaded: an old single-number curriculum becomes one per mode)
    if verbose and (now["throw_stage"], now["objects_unlocked"]) != (saved["throw_stage"], saved["objects_unlocked"]):
        print(f"note: the teacher's curricula (throw stages {now['throw_stage']}, objects {now['objects_unlocked']}, "
              f"[underhand, overhand]) replace the resumed student's ({saved['throw_stage']}, "
              f"{saved['objects_unlocked']}): it was distilled from another teacher", file=sys.stderr)


def make_buffer(cfg: StudentCfg, env, student: StudentPolicy, critic: StudentCritic | None = None) -> dict:
    """Rollout storage: (T, N, ...) tensors on the env's device, allocated once and written by step index. With a
    critic (ppo_coef > 0) also what the PPO term needs."""
    T, N, C, dev = cfg.horizon, cfg.num_envs, cfg.horizon // cfg.seq_len, env.device
    buf = {"depth": torch.zeros(T, N, 1, cfg.depth_height, cfg.depth_width, dtype=torch.float16, device=dev),
           "proprio": torch.zeros(T, N, env.obs_dims["proprio"], device=dev),
           "starts": torch.zeros(T, N, dtype=torch.bool, device=dev),  # obs[t] is a new episode's first obs
           "label": torch.zeros(T, N, env.num_actions, device=dev),
           "aux_target": torch.zeros(T, N, 3, device=dev),
           "h0": torch.zeros(C, student.trunk.state_size, N, student.trunk.rnn_hidden, device=dev)}  # per chunk
    if cfg.image_aux_coef > 0:
        buf["image_aux_target"] = torch.zeros(T, N, 3, device=dev)
        buf["image_aux_mask"] = torch.zeros(T, N, dtype=torch.bool, device=dev)  # the object was thrown at frame time
    if critic is not None:
        buf.update({
            "critic_obs": {k: torch.zeros(T, N, env.obs_dims[k], device=dev) for k in critic.keys},
            "critic_h0": torch.zeros(C, critic.trunk.state_size, N, critic.trunk.rnn_hidden, device=dev),
            "actions": torch.zeros(T, N, env.num_actions, device=dev),  # the unclipped Gaussian samples
            "log_probs": torch.zeros(T, N, device=dev),  # of the actions, under the student that drew them
            "values": torch.zeros(T, N, device=dev),  # in scaled reward units
            "rewards": torch.zeros(T, N, device=dev),  # env reward * reward_scale
            "dones": torch.zeros(T, N, dtype=torch.bool, device=dev),  # episode ended at step t (a time-out too)
            # False where the world waited for its throw (env info["waiting"]): the action had no effect, so it is
            # left out of the PPO surrogate (as the teacher's)
            "acted": torch.ones(T, N, dtype=torch.bool, device=dev),
            "last_value": torch.zeros(N, device=dev),  # V(s_T) for the bootstrap
        })
    return buf


def start_cursor(env, student: StudentPolicy, teacher, critic: StudentCritic | None = None,
                 stagger: bool = False) -> dict:
    """Where collect() continues from after env.reset(stagger): the first obs and zero recurrent states."""
    obs = env.reset(stagger=stagger)
    N, dev = env.num_envs, env.device
    cursor = {"obs": obs, "h_student": student.initial_hidden(N, dev), "h_teacher": teacher.initial_hidden(N, dev),
              "starts": torch.ones(N, dtype=torch.bool, device=dev)}
    if critic is not None:
        cursor["h_critic"] = critic.initial_hidden(N, dev)
    return cursor


@torch.no_grad()
def collect(env, student: StudentPolicy, teacher, buf: dict, cursor: dict, cfg: StudentCfg,
            critic: StudentCritic | None = None, drive_prob: float = 0.0) -> tuple[dict, dict]:
    """T steps of all worlds with the student acting; stores its inputs and the teacher's labels, and with a critic
    its sampled actions, their log-probs, the values, rewards and dones (the critic draws no random numbers, so the
    student's actions are the same with or without it). With drive_prob > 0, an episode starting in this rollout is
    driven by the teacher's action with that probability (StudentCfg.teacher_drive_prob); the success counts are of
    the student's episodes alone."""
    obs, h_s, h_t, starts = cursor["obs"], cursor["h_student"], cursor["h_teacher"], cursor["starts"]
    h_c = cursor.get("h_critic")
    driven = cursor.get("teacher_driven", torch.zeros_like(starts))
    zero = torch.zeros((), device=env.device)
    succ, ended, driven_steps = zero.clone(), zero.clone(), zero.clone()
    for t in range(cfg.horizon):
        if t % cfg.seq_len == 0:
            buf["h0"][t // cfg.seq_len] = h_s  # the state each stored sequence starts from
            if critic is not None:
                buf["critic_h0"][t // cfg.seq_len] = h_c
        buf["depth"][t] = obs["depth"].half()
        buf["proprio"][t] = obs["proprio"]
        buf["starts"][t] = starts
        buf["aux_target"][t] = env.obs_field(obs[AUX_TRUTH_OBS[cfg.aux_target]], "obj_minus_palm")
        if cfg.image_aux_coef > 0:  # obs["policy"] is as old as the frame; before the throw the object is parked
            buf["image_aux_target"][t] = env.obs_field(obs["policy"], "obj_pos")
            buf["image_aux_mask"][t] = env.obs_field(obs["policy"], "thrown")[:, 0] > 0.5
        label, h_t = teacher.act_deterministic({"policy": obs["policy"], "critic": obs["critic"]}, h_t)
        buf["label"][t] = label.clamp(-1.0, 1.0) if cfg.label_clamp else label
        if critic is not None:
            for k in critic.keys:
                buf["critic_obs"][k][t] = obs[k]
            value, h_c = critic.value(obs, h_c)
            buf["values"][t] = value
        mean, _, h_s = student.step(obs, h_s)
        if cfg.teacher_drive_prob > 0:  # a world keeps its driver until its episode ends (after the decay too)
            driven = torch.where(starts, torch.rand(starts.shape, device=starts.device) < drive_prob, driven)
            mean_acted = torch.where(driven.unsqueeze(-1), label, mean)
            driven_steps += driven.sum()
        else:
            mean_acted = mean
        noise_std = torch.exp(student.log_std) if cfg.action_std is None else cfg.action_std
        action = mean_acted + noise_std * torch.randn_like(mean) if cfg.action_noise else mean_acted
        obs, reward, done, info = env.step(action.clamp(-1.0, 1.0))
        if critic is not None:
            buf["actions"][t] = action
            buf["log_probs"][t] = gaussian_log_prob(action, mean, student.log_std)
            buf["rewards"][t] = reward * cfg.reward_scale
            buf["dones"][t] = done
            if "waiting" in info:
                buf["acted"][t] = ~info["waiting"]
        # a world whose first throw is held back (env.reset(stagger)) starts afresh at every step until its normal wait
        starts = done | info["held_back"] if "held_back" in info else done
        if critic is not None:
            h_c = reset_hidden(h_c, starts)
        h_s = reset_hidden(h_s, starts)
        h_t = reset_hidden(h_t, starts)
        succ += (done & info["success"] & ~driven).sum()
        ended += (done & ~driven).sum()
    cursor = {"obs": obs, "h_student": h_s, "h_teacher": h_t, "starts": starts, "teacher_driven": driven}
    if critic is not None:
        # V(s_T) for the bootstrap; its new state is discarded: the next rollout's first step recomputes it from h_c
        buf["last_value"] = critic.value(obs, h_c)[0]
        cursor["h_critic"] = h_c
    return cursor, {"success": succ, "episodes": ended, "teacher_driven_steps": driven_steps}


def masked_square_error(est: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error per component of (..., D) estimates over the positions where mask (...) is True; 0 where
    none is."""
    weight = mask.unsqueeze(-1).float()
    return ((est - target).square() * weight).sum() / (est.shape[-1] * weight.sum()).clamp_min(1.0)


def aux_square_error(est: torch.Tensor, target: torch.Tensor, near_scale: float = 0.0) -> torch.Tensor:
    """Mean squared error of (..., 3) object-minus-palm estimates; near_scale > 0 (m): each position weighted by
    1 / (|target| + near_scale), the weights normalised to a mean of 1 (StudentCfg.aux_near_scale)."""
    err = (est - target).square()
    if near_scale <= 0:
        return err.mean()
    weight = 1.0 / (target.norm(dim=-1, keepdim=True) + near_scale)
    return (err * weight).mean() / weight.mean()


def distill_loss(mean: torch.Tensor, aux: torch.Tensor, batch: dict, teacher_std: torch.Tensor, cfg: StudentCfg,
                 image_aux: torch.Tensor | None = None):
    """Imitation (+ aux) loss of the student's outputs on stored sequences, all (L, B, ...). With image_aux (the image
    head's estimates) -> (total, imitation, aux, image aux), the last the mean over the frames of a thrown object."""
    weight = 1.0 / teacher_std.square() if cfg.std_weighted else torch.ones_like(teacher_std)
    imitation = ((mean - batch["label"]).square() * weight).mean()
    aux_loss = aux_square_error(aux, batch["aux_target"], cfg.aux_near_scale)
    total = imitation + cfg.aux_coef * aux_loss
    if image_aux is None:
        return total, imitation, aux_loss
    image_loss = masked_square_error(image_aux, batch["image_aux_target"], batch["image_aux_mask"])
    return total + cfg.image_aux_coef * image_loss, imitation, aux_loss, image_loss


def ppo_surrogate(mean: torch.Tensor, log_std: torch.Tensor, batch: dict, cfg: StudentCfg):
    """The teacher's clipped PPO surrogate of the stored sampled actions under the student's current Gaussian
    (L, B, A). Returns (loss, KL(old || new) k3 estimate, clip fraction)."""
    log_ratio = gaussian_log_prob(batch["actions"], mean, log_std) - batch["log_probs"]
    return clipped_surrogate(log_ratio, batch["advantages"], batch["acted"], cfg.clip)


def critic_loss(critic: StudentCritic, batch: dict, cfg: StudentCfg) -> torch.Tensor:
    """The teacher's clipped value loss, in normalised units, around the rollout's values."""
    value_n = critic.sequence({k: batch["critic_obs/" + k] for k in critic.keys}, batch["critic_h0"], batch["starts"])
    return clipped_value_loss(value_n, batch["returns_n"], batch["old_values_n"], cfg.value_clip)


def update(student, optimizer, buf: dict, teacher_std, cfg: StudentCfg, gen: torch.Generator,
           critic: StudentCritic | None = None, critic_optimizer=None, ppo_active: bool = False) -> dict:
    """Minibatches of whole sequences (world x time chunk), TBPTT over seq_len steps.

    Without a critic: the DAgger update. With one (ppo_coef > 0): GAE over the rollout, and every minibatch also
    takes a critic step; ppo_active adds ppo_coef x the PPO surrogate to the student's loss (one backward, one clip,
    one Adam step, as before). The PPO keys are NaN while it is off.
    """
    if ppo_active and critic is None:
        raise ValueError("the PPO term needs the critic")
    T, N, L = cfg.horizon, cfg.num_envs, cfg.seq_len
    chunks = T // L
    dev = buf["label"].device

    def chunked(x):  # (T, N, ...) -> (L, chunks * N, ...): one column per stored sequence
        return x.reshape(chunks, L, N, *x.shape[2:]).transpose(0, 1).reshape(L, chunks * N, *x.shape[2:])

    def chunked_h0(h):  # (chunks, S, N, H) -> (S, chunks * N, H), columns as chunked()
        return h.permute(1, 0, 2, 3).reshape(h.shape[1], chunks * N, -1)

    image_aux = cfg.image_aux_coef > 0
    data = {k: chunked(buf[k]) for k in ("depth", "proprio", "starts", "label", "aux_target")
            + (("image_aux_target", "image_aux_mask") if image_aux else ())}
    h0 = chunked_h0(buf["h0"])
    names = ["loss/total", "loss/imitation", "loss/aux"] + (["loss/image_aux"] if image_aux else [])
    if critic is not None:
        names += ["loss/value", "loss/ppo", "ppo/kl", "ppo/clip_frac"]
        # time-outs end an episode like any other end (TeacherCfg.bootstrap_timeouts default False)
        advantages, returns = compute_gae(buf["rewards"], buf["values"], buf["dones"], buf["last_value"], cfg.gamma,
                                          cfg.lam)
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)  # whole-batch, as the teacher
        if critic.value_normalizer is not None:
            critic.value_normalizer.update(returns)  # first, as the teacher's ppo_update
        data.update(actions=chunked(buf["actions"]), log_probs=chunked(buf["log_probs"]),
                    acted=chunked(buf["acted"]).float(), advantages=chunked(advantages),
                    returns_n=chunked(critic.normalize_value(returns)),
                    old_values_n=chunked(critic.normalize_value(buf["values"])),
                    **{"critic_obs/" + k: chunked(v) for k, v in buf["critic_obs"].items()})
        critic_h0 = chunked_h0(buf["critic_h0"])
    off = torch.full((), math.nan, device=dev)
    stats = torch.zeros(len(names), device=dev)
    steps = 0
    for _ in range(cfg.epochs):
        order = torch.randperm(chunks * N, generator=gen).to(dev)
        for mb in order.chunk(cfg.num_minibatches):
            batch = {k: v[:, mb] for k, v in data.items()}
            batch["h0"] = h0[:, mb]
            batch["starts"] = batch["starts"].clone()
            batch["starts"][0] = False  # h0 already is the state after any reset at the chunk's first step
            mean, aux, *image_est = student.sequence({"depth": batch["depth"].float(), "proprio": batch["proprio"]},
                                                     batch["h0"], batch["starts"], image_aux=image_aux)
            loss, *logged = distill_loss(mean, aux, batch, teacher_std, cfg, *image_est)
            if ppo_active:
                policy_loss, kl, clip_frac = ppo_surrogate(mean, student.log_std, batch, cfg)
                loss = loss + cfg.ppo_coef * policy_loss
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            all_reduce_grads_(student.parameters())  # torchrun: mean gradient over ranks (no-op in one process)
            torch.nn.utils.clip_grad_norm_(student.parameters(), cfg.max_grad_norm)
            optimizer.step()
            if critic is not None:  # disjoint parameters and graph: its own backward, clip and Adam
                batch["critic_h0"] = critic_h0[:, mb]
                value_loss = critic_loss(critic, batch, cfg)
                critic_optimizer.zero_grad(set_to_none=True)
                value_loss.backward()
                all_reduce_grads_(critic.parameters())
                torch.nn.utils.clip_grad_norm_(critic.parameters(), cfg.max_grad_norm)
                critic_optimizer.step()
                logged += [value_loss] + ([policy_loss, kl, clip_frac] if ppo_active else [off, off, off])
            stats += torch.stack([loss.detach()] + [x.detach() for x in logged])
            steps += 1
    return dict(zip(names, all_reduce_mean_(stats / steps).tolist()))


# a committed checkpoint (checkpoints/student.pt) is slimmed of the Adam moments (half of a PPO student's file, which
# also holds its critic's): resuming it restarts both Adams at --lr and --critic-lr; weights, counters, RNGs continue
SLIM_DROPS = ("optimizer", "critic_optimizer")
RESUME_KEYS = ("format", "student", "update", "rng")
COUNTERS = {"update": 0, "env_steps": 0, "wall_s": 0.0,
            "imitation_ema": None,  # running mean of loss/imitation (IMITATION_EMA_DECAY), for ppo_start_imitation
            "ppo_started_at": None,  # updates done when the PPO term joined; None: not (yet)
            "lr_warmup_from": 0}  # updates done when the student's Adam last started afresh (student_lr)


def make_checkpoint(cfg: StudentCfg, student: StudentPolicy, optimizer, env, gen: torch.Generator, counters: dict,
                    critic: StudentCritic | None = None, critic_optimizer=None) -> dict:
    """Everything the next update depends on, as plain data (see models.save_checkpoint)."""
    payload = {"format": CHECKPOINT_FORMAT, "student": student.state_dict(), "model": student.describe(),
               "optimizer": optimizer.state_dict(), "env": env.state_dict(),  # env: its toss RNG (curricula frozen)
               **{k: counters[k] for k in COUNTERS},
               "rng": {**capture_rng_state(), "shuffle": gen.get_state()},  # shuffle: the minibatch order
               "config": dataclasses.asdict(cfg), "teacher": cfg.teacher,
               "env_cfg": dataclasses.asdict(env.cfg)}  # what evaluate.py rebuilds (the start poses among it)
    if critic is not None:  # the PPO term's value function (with its value normaliser) and its Adam
        payload.update(critic=critic.state_dict(), critic_optimizer=critic_optimizer.state_dict())
    return payload


def restore_checkpoint(payload: dict, path: str, student: StudentPolicy, optimizer, env, gen: torch.Generator,
                       critic: StudentCritic | None = None, critic_optimizer=None) -> dict:
    """Load a make_checkpoint() payload into live objects (not the global RNGs); returns the counters. Raises
    CheckpointError. Older checkpoints still load: without env or shuffle state those start afresh; a checkpoint
    without a critic (a pure DAgger run, resumed with ppo_coef > 0) leaves the critic the teacher's fresh copy."""
    if payload["format"] != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path!r} is not a student checkpoint")
    load_state_checked(student, payload["student"], path, "student")
    if "optimizer" in payload:  # absent from a slimmed checkpoint (SLIM_DROPS): Adam starts afresh
        load_state_checked(optimizer, payload["optimizer"], path, "optimizer")
    if critic is not None and "critic" in payload:
        load_state_checked(critic, payload["critic"], path, "critic")
        if "critic_optimizer" in payload:
            load_state_checked(critic_optimizer, payload["critic_optimizer"], path, "critic_optimizer")
    if "env" in payload:
        env.load_state_dict(payload["env"])
    if "shuffle" in payload.get("rng", {}):
        gen.set_state(payload["rng"]["shuffle"].cpu())
    return {k: payload.get(k, default) for k, default in COUNTERS.items()}


def slim_checkpoint(src: str, dst: str) -> int:
    """Copy a student checkpoint without its Adam moments (SLIM_DROPS), as checkpoints/student.pt is committed; a
    resume from it continues the weights (the critic's too), counters and RNGs. Returns the bytes written."""
    payload = load_checkpoint(src, "cpu", RESUME_KEYS)
    if payload["format"] != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{src!r} is not a student checkpoint")
    save_checkpoint(dst, {k: v for k, v in payload.items() if k not in SLIM_DROPS})
    return os.path.getsize(dst)


def export_onnx(student_path: str, teacher_path: str | None, out: str, device: str = "cpu") -> list[str]:
    """Student (and teacher) policy step to ONNX: inputs, hidden in -> action, hidden out. Returns written paths."""
    student, _ = load_policy(student_path, device, "student")
    student.eval()
    d = student.obs_dims
    h0 = student.initial_hidden(2, device)
    written = []
    torch.onnx.export(PolicyStep(student), (torch.rand(2, *d["depth"]) * 3, torch.randn(2, d["proprio"]), h0), out,
                      input_names=["depth", "proprio", "hidden"], output_names=["action", "hidden_out"],
                      dynamic_axes={"depth": {0: "batch"}, "proprio": {0: "batch"}, "hidden": {1: "batch"},
                                    "action": {0: "batch"}, "hidden_out": {1: "batch"}}, dynamo=False)
    written.append(out)
    if teacher_path and os.path.exists(teacher_path):
        teacher, _ = load_teacher(teacher_path, device)
        teacher_out = os.path.splitext(out)[0] + "_teacher.onnx"
        th = teacher.initial_hidden(2, device)["actor"]
        torch.onnx.export(PolicyStep(teacher), (torch.randn(2, teacher.obs_dims["policy"]), th), teacher_out,
                          input_names=["policy", "hidden"], output_names=["action", "hidden_out"],
                          dynamic_axes={"policy": {0: "batch"}, "hidden": {1: "batch"}, "action": {0: "batch"},
                                        "hidden_out": {1: "batch"}}, dynamo=False)
        written.append(teacher_out)
    return written


def train(cfg: StudentCfg, env=None, teacher=None, teacher_payload=None) -> dict:
    start = time.time()
    rank, world, _, rank_device = init_distributed()  # torchrun; WORLD_SIZE 1 changes nothing
    main_rank = is_main()
    if world > 1 and env is None and (cfg.device is None or cfg.device.startswith("cuda")):
        cfg = dataclasses.replace(cfg, device=rank_device)
    cfg = resolve(cfg)
    torch.manual_seed(cfg.seed + rank)
    if teacher is None:
        teacher, teacher_payload = load_teacher(cfg.teacher, cfg.device)
    cfg = fill_from_teacher(cfg, teacher_payload)
    env = env or make_env(cfg, teacher_payload, rank)
    resume = load_checkpoint(cfg.resume, cfg.device, RESUME_KEYS) if cfg.resume else None
    restarts = {"optimizer": f"the student's Adam restarts, warming up to --lr {cfg.lr:g} over "
                             f"{cfg.lr_warmup_updates} updates",
                "critic_optimizer": f"the critic's at --critic-lr {cfg.critic_lr:g}"}
    slimmed = [] if resume is None else [k for k in SLIM_DROPS if k not in resume
                                         and (k == "optimizer" or "critic" in resume)]  # (DAgger ones had no critic)
    if slimmed and main_rank:
        print(f"WARNING: {cfg.resume} holds no {' or '.join(slimmed)} state (a slimmed checkpoint): "
              f"{'; '.join(restarts[k] for k in slimmed)}; the weights, counters and curves continue", file=sys.stderr)
    run_dir = run_dir_for(cfg.resume if resume else None, cfg.log_dir, cfg.name, "student")
    if main_rank:
        os.makedirs(run_dir, exist_ok=True)
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            json.dump(dataclasses.asdict(cfg), f, indent=2)
    net_cfg = dataclasses.replace(cfg.net, depth_near=env.cfg.depth_near, depth_far=env.cfg.depth_far,
                                    depth_fov_deg=env.cfg.depth_fov_deg)
    student = StudentPolicy(env.obs_dims, env.num_actions, net_cfg).to(cfg.device)
    broadcast_module_(student)  # rank 0's initial weights on every rank
    optimizer = torch.optim.Adam(student.parameters(), lr=cfg.lr)
    # the PPO term's value function: the teacher's critic, copied (the same on every rank: no broadcast needed)
    critic = StudentCritic(teacher).to(cfg.device) if cfg.ppo_coef > 0 else None
    critic_optimizer = torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr) if critic is not None else None
    gen = torch.Generator().manual_seed(cfg.seed)  # minibatch order, common to all ranks
    counters = dict(COUNTERS)
    if resume:
        counters = restore_checkpoint(resume, cfg.resume, student, optimizer, env, gen, critic, critic_optimizer)
        if "optimizer" in slimmed:  # a fresh Adam: warm up again (the critic's starts at critic_lr, as in a fresh run)
            counters["lr_warmup_from"] = counters["update"]
        if "env" in teacher_payload:
            freeze_curricula_at_teacher(env, teacher_payload["env"], main_rank)
        if rank > 0:  # the checkpoint holds rank 0's env RNG: the others draw tosses of their own
            env.gen.manual_seed(cfg.seed + rank + 7919 * counters["update"])
    teacher_std = torch.exp(teacher._log_std()).detach()  # state-independent sigma of the teacher, (A,)

    T, N = cfg.horizon, cfg.num_envs
    buf = make_buffer(cfg, env, student, critic)
    cursor = start_cursor(env, student, teacher, critic, cfg.stagger_first_throws)
    if resume:
        if rank == 0:
            restore_rng_state(resume["rng"])
        else:  # only rank 0's RNG is saved: the others reseed (so a checkpoint resumes with any N)
            torch.manual_seed(cfg.seed + rank + 7919 * counters["update"])
    ckpt_path = os.path.join(run_dir, "checkpoint.pt")
    csv_path = os.path.join(run_dir, "progress.csv")
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm
    writer, log = None, None
    if main_rank:  # rank 0 alone logs and checkpoints
        writer = SummaryWriter(run_dir, purge_step=counters["env_steps"] + 1 if resume else None)
        log = CsvLog(csv_path, counters["update"] if resume else None)  # resume: rows past the checkpoint dropped
    bar = tqdm(total=cfg.max_updates, initial=counters["update"], unit="upd", desc=os.path.basename(run_dir),
               disable=not main_rank)
    wall_before, budget = counters["wall_s"], (cfg.max_minutes or math.inf) * 60
    warn_if_budget_spent(wall_before, budget, cfg.max_minutes)
    rows = []

    def save():
        if not main_rank:
            return
        save_checkpoint(ckpt_path, make_checkpoint(cfg, student, optimizer, env, gen, counters, critic,
                                                   critic_optimizer))

    sync = torch.cuda.synchronize if str(cfg.device).startswith("cuda") else (lambda: None)
    try:
        # rank 0's clock decides for all ranks, so they leave the loop together
        while broadcast_object((cfg.max_updates is None or counters["update"] < cfg.max_updates) and
                               wall_before + time.time() - start < budget):
            t0 = time.time()
            for g in optimizer.param_groups:
                g["lr"] = student_lr(cfg, counters)
            ppo_active = ppo_should_start(cfg, counters)  # the same on every rank: counters come from reduced stats
            if ppo_active and counters["ppo_started_at"] is None:
                counters["ppo_started_at"] = counters["update"]
                if main_rank:
                    bar.write(f"PPO term on from update {counters['update'] + 1} (imitation loss running mean "
                              f"{counters['imitation_ema']})")
            cursor, roll = collect(env, student, teacher, buf, cursor, cfg, critic, teacher_drive_prob(cfg, counters))
            sync()  # once per update, so that the log can split the time between collecting and learning
            t1 = time.time()
            roll = {k: all_reduce_sum_(v) for k, v in roll.items()}  # global success rate
            stats = update(student, optimizer, buf, teacher_std, cfg, gen, critic, critic_optimizer, ppo_active)
            sync()
            t2 = time.time()
            # after the gradient steps, so the update saw the same normalisation the rollout acted with
            student.proprio_normalizer.update(buf["proprio"])
            ema = counters["imitation_ema"]
            counters["imitation_ema"] = stats["loss/imitation"] if ema is None else \
                IMITATION_EMA_DECAY * ema + (1 - IMITATION_EMA_DECAY) * stats["loss/imitation"]
            if critic is not None:
                stats.update({"ppo/active": float(ppo_active), "loss/imitation_ema": counters["imitation_ema"],
                              "policy/std": float(torch.exp(student.log_std.detach()).mean())})
            counters["update"] += 1
            counters["env_steps"] += T * N * world
            counters["wall_s"] = wall_before + time.time() - start
            episodes = float(roll["episodes"])
            row = {"update": counters["update"], "env_steps": counters["env_steps"], "wall_s": counters["wall_s"],
                   "success_rate": float(roll["success"]) / episodes if episodes else math.nan,
                   "perf/env_steps_per_s": T * N * world / (time.time() - t0), "perf/collect_s": t1 - t0,
                   "perf/learn_s": t2 - t1, "lr": optimizer.param_groups[0]["lr"], **stats}
            if cfg.teacher_drive_prob > 0:
                row["dagger/teacher_driven"] = float(roll["teacher_driven_steps"]) / (T * N * world)
            rows.append(row)
            if not main_rank:
                continue
            log.append(row)
            for k, v in row.items():
                if k != "update" and not (isinstance(v, float) and math.isnan(v)):
                    writer.add_scalar(k, v, counters["env_steps"])
            ppo_postfix = {"ppo": f"{stats['loss/ppo']:.3f}", "value": f"{stats['loss/value']:.3f}"} \
                if critic is not None else {}
            bar.set_postfix(imit=f"{stats['loss/imitation']:.3f}", aux=f"{stats['loss/aux']:.4f}", **ppo_postfix,
                            succ=f"{row['success_rate']:.2f}", sps=f"{row['perf/env_steps_per_s']:.0f}")
            bar.update(1)
            if counters["update"] % cfg.checkpoint_every == 0:
                save()
    except KeyboardInterrupt:
        print("\ninterrupted: saving a checkpoint", file=sys.stderr)
    finally:
        bar.close()
    save()
    if writer is not None:
        writer.close()
    return {"run_dir": run_dir, "checkpoint": ckpt_path, "update": counters["update"],
            "env_steps": counters["env_steps"], "wall_s": counters["wall_s"], "last": rows[-1] if rows else {}}


def config_from_argv(argv: list[str]) -> StudentCfg:
    """The command line's config. With --resume, the saved run's config is the default and flags given now override
    it, so a resumed student keeps its worlds, image size and camera aim unless told otherwise."""
    cfg = config_from_args(StudentCfg, argv, description=__doc__.split("\n")[0])
    if not cfg.resume or cfg.export_onnx:
        return cfg
    saved = load_checkpoint(cfg.resume, "cpu", ("config",))["config"]
    saved.pop("device", None)  # the machine that resumes picks its own
    return config_from_args(StudentCfg, argv, defaults=dataclass_from_dict(StudentCfg, saved))


def main(argv: list[str]):
    try:
        cfg = config_from_argv(argv)
        if cfg.export_onnx:
            if not cfg.checkpoint:
                raise SystemExit("--export-onnx needs --checkpoint PATH (a student checkpoint)")
            for path in export_onnx(cfg.checkpoint, cfg.teacher, cfg.export_onnx):
                print("wrote", path)
            return None
        summary = train(cfg)
    except CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)
    if is_main():
        print(json.dumps({k: v for k, v in summary.items() if k != "last"}, indent=2))
    shutdown_distributed()
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
