"""Is the depth student's trouble seeing, or acting? How well its auxiliary head locates the object relative to the palm.

Run from the repository root (CPU is enough: under 6 minutes on 2 cores with the defaults, env build included):
    python docs/student_aux_diagnosis.py [--checkpoint checkpoints/student.pt] [--worlds 32] [--steps 260]

Rolls the student (deterministic, evaluation randomisation: full throw ranges, every training object, both modes) and
compares its aux estimate of object-minus-palm with the truth it was trained on (its StudentCfg.aux_target: the
critic's, noise-free and undelayed, for students saved before 2026-12-18; else as the teacher observes it). Prints the
RMS error per axis, for each throw mode and for bands of the true object-palm distance, next to the spread of the
truth itself (the RMS error of always guessing the band's mean: an estimate no better than that has learned nothing).
Steps in the wait before a throw are left out.

--visibility also splits each band by whether the object is in the frame the student was given at that step (its
depth frame is as old as its other observations): the object's pixels in the true depth of that frame, counted as in
docs/depth_visibility.py's object_pixels (against a second render with the object moved 50 m up), seen = at least 1. Two more renders
a step: about twice the run time.

--imitation also labels every step with the frozen teacher's deterministic action on the same worlds' privileged
observations (as train_student.py's DAgger collection does) and prints, per subset, how far the student's action mean
is from it: the RMS difference over the 6 arm and the 16 hand actions (action units, [-1, 1]), and the training
imitation loss (each dimension's squared difference / sigma_teacher^2, the mean over dimensions) split into the arm's
and the hand's shares of it; a row for the steps before the throw too (waiting: in training's loss, no effect on the
world). The env clamps every action to [-1, 1], the teacher's action means are not: the last columns give the share
of the teacher's action dimensions outside [-1, 1], and the RMS difference and the imitation loss of the two actions as
the env applies them (both clamped). Then, over consecutive thrown steps of one episode, how much each applied action
changes from one step to the next, and the student's RMS gap to the teacher's applied action against its gap to a
centred 5-step running mean of it (how much of the gap is the teacher's step-to-step jitter, which the student's
smoother actions could not follow). --no-obs-noise zeroes every observation noise of the env (CatchEnvCfg.noise_*
but the start pose): run with and without it to see how much of that jitter the noise makes.
"""
import argparse
import dataclasses
import os
import sys

import torch
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
wp.config.enable_backward = False

from depth_visibility import object_pixels  # noqa: E402  (docs/, this script's own folder)
from env import CatchEnv, CatchEnvCfg, MODE_NAMES  # noqa: E402
from evaluate import EvalArgs, load_student, make_env_cfg, seed_everything  # noqa: E402
from models import dataclass_from_dict, reset_hidden  # noqa: E402
from train_student import AUX_TRUTH_OBS, StudentCfg, load_teacher  # noqa: E402

DIST_BANDS_M = (0.0, 0.3, 0.6, 1.2, 3.0)  # true |object - palm|, m
ARM_ACTIONS = 6  # the first actions drive the arm (env.py), the other 16 the hand
SMOOTH_STEPS = 5  # the centred running mean of the teacher's applied actions that --imitation compares with
# CatchEnvCfg's observation noise (std devs), zeroed by --no-obs-noise: its noise_* fields but the start pose's
OBS_NOISE = tuple(f.name for f in dataclasses.fields(CatchEnvCfg) if f.name.startswith("noise_")
                  and f.name != "noise_start_pose")


def distance_bands(dist: torch.Tensor, sel: torch.Tensor):
    """(label, mask) for each band of DIST_BANDS_M: the steps of sel whose true object-palm distance falls in it."""
    for lo, hi in zip(DIST_BANDS_M[:-1], DIST_BANDS_M[1:]):
        yield f"{lo:.1f}-{hi:.1f} m", sel & (dist >= lo) & (dist < hi)


def mode_band_subsets(dist: torch.Tensor, mode: torch.Tensor, flying: torch.Tensor):
    """(row name, mask, is_band) for each throw mode's thrown steps, each followed by its distance bands: the rows of
    both tables."""
    for m, name in enumerate(MODE_NAMES):
        yield name, flying & (mode == m), False
        for band, in_band in distance_bands(dist, flying & (mode == m)):
            yield f"  {name} {band}", in_band, True


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", default="checkpoints/student.pt")
    p.add_argument("--worlds", type=int, default=32)
    p.add_argument("--steps", type=int, default=260)  # ~2 episodes of 2.6 s at 20 ms, with the waits
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--visibility", action="store_true", help="split each band by whether the object is in the frame")
    p.add_argument("--imitation", action="store_true", help="the student's actions against the teacher's, per band")
    p.add_argument("--no-obs-noise", action="store_true", help="every observation noise of the env at zero")
    p.add_argument("--teacher", default=None, help="with --imitation: the teacher (default: the one the student's "
                   "run was distilled from, its StudentCfg.teacher)")
    a = p.parse_args()
    seed_everything(a.seed)
    policy = load_student(a.checkpoint, a.device)
    trained_cfg = dataclass_from_dict(StudentCfg, policy.trained_cfg)
    trained_on = trained_cfg.aux_target
    student = policy.student
    teacher = teacher_std = None
    if a.imitation:
        teacher_path = a.teacher or trained_cfg.teacher
        teacher, _ = load_teacher(teacher_path, a.device)
        teacher_std = torch.exp(teacher._log_std()).detach()
    env_cfg = make_env_cfg(EvalArgs(seed=a.seed), "train", policy=policy)
    if a.no_obs_noise:
        env_cfg = dataclasses.replace(env_cfg, **{k: 0.0 for k in OBS_NOISE})
    env = CatchEnv(a.worlds, a.device, env_cfg)
    policy.check_env(env)
    obs = env.reset()
    # index k: the object's pixels in the frame rendered by reset (k = 0) or by step k
    pixels_at = torch.zeros(a.steps + 1, a.worlds, dtype=torch.long, device=env.device)
    if a.visibility:
        pixels_at[0] = object_pixels(env)
    worlds = torch.arange(a.worlds, device=env.device)
    seen = []  # per step: the object has a pixel in the frame the student was given
    hidden = student.initial_hidden(a.worlds, a.device)
    starts = torch.ones(a.worlds, dtype=torch.bool, device=a.device)
    h_teacher = teacher.initial_hidden(a.worlds, a.device) if teacher is not None else None
    est, truth, mode, flying, acted, labels, began = [], [], [], [], [], [], []
    with torch.no_grad():
        for i in range(a.steps):
            hidden = reset_hidden(hidden, starts)
            began.append(starts.clone())  # an episode begins at this step
            if teacher is not None:
                h_teacher = reset_hidden(h_teacher, starts)
                label, h_teacher = teacher.act_deterministic({"policy": obs["policy"], "critic": obs["critic"]},
                                                             h_teacher)
                labels.append(label)
            action, aux, hidden = student.step({"depth": obs["depth"], "proprio": obs["proprio"]}, hidden)
            target = env.obs_field(obs[AUX_TRUTH_OBS[trained_on]], "obj_minus_palm")
            if a.visibility:  # obs came from index i; its frame was rendered at i - latency
                frame = (i - env.obs_latency).clamp_min(0)  # before 0: reset's frame (the history fill)
                seen.append(pixels_at[frame, worlds] > 0)
            obs, _, done, info = env.step(action.clamp(-1.0, 1.0))
            if a.visibility:
                pixels_at[i + 1] = object_pixels(env)
            est.append(aux[:, :3])
            acted.append(action)
            truth.append(target)
            mode.append(info["mode"].long())
            flying.append(~info["waiting"])  # this step's action acted on a throw in flight or in the hand
            starts = done.clone()
    est, truth = torch.cat(est), torch.cat(truth)
    seen = torch.cat(seen) if a.visibility else None
    mode, flying = torch.cat(mode), torch.cat(flying)
    dist = truth.norm(dim=-1)
    if teacher is not None:
        imitation_table(torch.cat(acted), torch.cat(labels), teacher_std, dist, mode, flying)
        smoothness_table(torch.stack(acted), torch.stack(labels), torch.stack(began), flying.view(a.steps, a.worlds))
    print(f"{a.checkpoint}: {int(flying.sum())} world-steps in flight ({a.worlds} worlds x {a.steps} steps); "
          f"truth: {trained_on} (StudentCfg.aux_target)")
    print(f"{'subset':<24}{'steps':>7}  {'RMS error x/y/z (m)':>22}  {'spread of truth x/y/z (m)':>27}")

    def row(name: str, sel: torch.Tensor) -> None:
        n = int(sel.sum())
        if n < 2:
            return
        err = (est[sel] - truth[sel]).square().mean(0).sqrt()
        spread = truth[sel].std(0)
        print(f"{name:<24}{n:>7}  {'/'.join(f'{v:.3f}' for v in err.tolist()):>22}  "
              f"{'/'.join(f'{v:.3f}' for v in spread.tolist()):>27}")

    row("all", flying)
    for name, sel, is_band in mode_band_subsets(dist, mode, flying):
        row(name, sel)
        if is_band and a.visibility:
            row("    in the frame", sel & seen)
            row("    not in it", sel & ~seen)


def imitation_table(action: torch.Tensor, label: torch.Tensor, teacher_std: torch.Tensor, dist: torch.Tensor,
                    mode: torch.Tensor, flying: torch.Tensor) -> None:
    """The student's action means (M, A) against the teacher's labels (M, A), per subset (--imitation)."""
    diff = action - label
    weighted = diff.square() / teacher_std.square()  # training's imitation loss per dimension
    print(f"imitation: the student's action mean - the teacher's (sigma_teacher arm "
          f"{'/'.join(f'{v:.2f}' for v in teacher_std[:ARM_ACTIONS].tolist())}, hand mean "
          f"{teacher_std[ARM_ACTIONS:].mean():.2f})")
    print(f"{'subset':<24}{'steps':>7}  {'RMS arm/hand':>13}  {'loss':>6}  {'arm share':>9}  {'hand share':>10}  "
          f"{'teacher outside [-1,1] arm/hand':>31}  {'RMS applied arm/hand':>20}  {'loss applied':>12}")
    applied = action.clamp(-1.0, 1.0) - label.clamp(-1.0, 1.0)
    outside = label.abs() > 1.0

    def row(name: str, sel: torch.Tensor) -> None:
        n = int(sel.sum())
        if n < 2:
            return
        arm_rms = diff[sel][:, :ARM_ACTIONS].square().mean().sqrt()
        hand_rms = diff[sel][:, ARM_ACTIONS:].square().mean().sqrt()
        per_dim = weighted[sel].mean(0)
        loss = per_dim.mean()
        arm_share = per_dim[:ARM_ACTIONS].sum() / per_dim.sum()
        out_arm = outside[sel][:, :ARM_ACTIONS].float().mean()
        out_hand = outside[sel][:, ARM_ACTIONS:].float().mean()
        app_arm = applied[sel][:, :ARM_ACTIONS].square().mean().sqrt()
        app_hand = applied[sel][:, ARM_ACTIONS:].square().mean().sqrt()
        app_loss = (applied[sel].square() / teacher_std.square()).mean()
        print(f"{name:<24}{n:>7}  {f'{arm_rms:.3f}/{hand_rms:.3f}':>13}  {loss:>6.2f}  {arm_share:>9.0%}  "
              f"{1 - arm_share:>10.0%}  {f'{out_arm:.0%}/{out_hand:.0%}':>31}  {f'{app_arm:.3f}/{app_hand:.3f}':>20}  "
              f"{app_loss:>12.2f}")

    row("all", torch.ones_like(flying))
    row("waiting", ~flying)
    row("thrown", flying)
    for name, sel, _ in mode_band_subsets(dist, mode, flying):
        row(name, sel)


def smoothness_table(action: torch.Tensor, label: torch.Tensor, began: torch.Tensor, flying: torch.Tensor) -> None:
    """Step-to-step change of the applied actions (T, W, A) over consecutive thrown steps of one episode, and the
    student's gap to the teacher's applied action and to its centred running mean (--imitation)."""
    student, teacher = action.clamp(-1.0, 1.0), label.clamp(-1.0, 1.0)
    consecutive = flying[1:] & flying[:-1] & ~began[1:]

    def rms(x: torch.Tensor) -> str:
        return f"{x[..., :ARM_ACTIONS].square().mean().sqrt():.3f}/{x[..., ARM_ACTIONS:].square().mean().sqrt():.3f}"

    # running mean over time within each world (an episode's edges and the waits are averaged in: they are few)
    T, W, A = teacher.shape
    smooth = torch.nn.functional.avg_pool1d(teacher.permute(1, 2, 0).reshape(W * A, 1, T), SMOOTH_STEPS, 1,
                                            SMOOTH_STEPS // 2, count_include_pad=False).reshape(W, A, T).permute(2, 0, 1)
    change_student = rms((student[1:] - student[:-1])[consecutive])
    change_teacher = rms((teacher[1:] - teacher[:-1])[consecutive])
    print(f"applied actions over {int(consecutive.sum())} consecutive thrown steps, RMS arm/hand: step-to-step change "
          f"student {change_student}, teacher {change_teacher}; student - teacher {rms((student - teacher)[flying])}, "
          f"student - the teacher's {SMOOTH_STEPS}-step running mean {rms((student - smooth)[flying])}, the teacher - "
          f"its running mean {rms((teacher - smooth)[flying])}")


if __name__ == "__main__":
    main()
