"""A student's catches in its own training env, counted as its training log counts them: with and without its noise.

Run from the repository root (CPU is enough: about 22 minutes on 2 cores for 100 rollouts of 64 worlds, ~2,900
episodes; run the two modes at once, one per core):
    python docs/student_train_catches.py --noise     # acts as in DAgger: its mean plus its own Gaussian noise
    python docs/student_train_catches.py             # its means (what evaluate.py scores)
    python docs/student_train_catches.py --action-std 0.1   # with another sigma (train_student.py --action-std)
    python docs/student_train_catches.py --checkpoint runs/student/checkpoint.pt --rollouts 40 --worlds 32
    python docs/student_train_catches.py --snap 0.8   # means past 0.8 in magnitude put on the bound
    python docs/student_train_catches.py --snap 0.8 --snap-only hand   # the hand's alone
    python docs/student_train_catches.py --teacher-takes hand [--teacher-within 0.3]   # the teacher's hand (near)
    python docs/student_train_catches.py --teacher-takes arm --teacher-beyond 0.6   # its arm while the object is far

Why: the training log (`success_rate` in progress.csv) and the evaluation protocol read a student differently (the
update-423 student logged 0.13 and evaluates at 0.17). This builds the env exactly as train_student.py does
(make_env: the teacher's saved env settings, its frozen curricula, random tosses, not evaluate.py's cycled objects
counted by launch) and runs train_student.collect itself (the teacher labels every step, as in training, though
nothing learns), so any difference left between the two numbers is the training run's, not the counting's.
Episodes that end in the first 4 rollouts are left out (all worlds start together; short failures end first).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import torch  # noqa: E402

WARMUP_ROLLOUTS = 4  # left out of the count: the first generation's short episodes end first


class SnappedStudent:
    """The student with every action mean (of `columns`) of magnitude >= threshold moved onto its bound (+-1), before
    any noise; everything else (its recurrent state, aux estimate, log std) is the wrapped student's."""

    def __init__(self, student, threshold: float, columns: slice = slice(None)):
        self.student, self.threshold, self.columns = student, threshold, columns

    def __getattr__(self, name):
        return getattr(self.student, name)

    def step(self, obs, hidden):
        mean, aux, hidden = self.student.step(obs, hidden)
        snapped = mean.clone()
        part = mean[:, self.columns]
        snapped[:, self.columns] = torch.where(part.abs() >= self.threshold, torch.sign(part), part)
        return snapped, aux, hidden


class RecordingTeacher:
    """The teacher, keeping its last deterministic action: collect labels each step before the student acts, so
    TeacherPartStudent reads the label of the same step."""

    def __init__(self, teacher):
        self.teacher, self.last = teacher, None

    def __getattr__(self, name):
        return getattr(self.teacher, name)

    def act_deterministic(self, obs, hidden):
        action, hidden = self.teacher.act_deterministic(obs, hidden)
        self.last = action
        return action, hidden


class TeacherPartStudent:
    """The student with the action means of `columns` replaced by the teacher's on the same step (only where the
    object is within `within_m` of the palm as the teacher observes it, or at least `beyond_m` from it, if given):
    which part of the action, and when, holds the student back."""

    def __init__(self, student, teacher: RecordingTeacher, columns: slice, env, within_m: float | None = None,
                 beyond_m: float | None = None, when: str = "always"):
        self.student, self.teacher, self.columns, self.env = student, teacher, columns, env
        self.within_m, self.beyond_m, self.when = within_m, beyond_m, when

    def __getattr__(self, name):
        return getattr(self.student, name)

    def step(self, obs, hidden):
        mean, aux, hidden = self.student.step(obs, hidden)
        taken = self.teacher.last[:, self.columns]
        teachers = torch.ones(mean.shape[0], 1, dtype=torch.bool, device=mean.device)
        if self.within_m is not None or self.beyond_m is not None:
            dist = self.env.obs_field(obs["policy"], "obj_minus_palm").norm(dim=-1, keepdim=True)
            teachers &= dist < self.within_m if self.within_m is not None else dist >= self.beyond_m
        if self.when != "always":  # before the throw the object is parked far away: "beyond" alone includes the wait
            thrown = self.env.obs_field(obs["policy"], "thrown") > 0.5
            teachers &= thrown if self.when == "thrown" else ~thrown
        taken = torch.where(teachers, taken, mean[:, self.columns])
        mixed = mean.clone()
        mixed[:, self.columns] = taken
        return mixed, aux, hidden


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", default="checkpoints/student.pt")
    p.add_argument("--teacher", default="checkpoints/teacher.pt")
    p.add_argument("--noise", action="store_true", help="act with the student's training noise (DAgger's)")
    p.add_argument("--action-std", type=float, default=None,
                   help="act with this sigma instead (StudentCfg.action_std, action units; implies --noise)")
    p.add_argument("--snap", type=float, default=None,
                   help="put every action mean at least this far from 0 on its bound (a test of a student whose "
                        "means stop short of it: docs/benchmarks.md, \"Clamped labels and less noise\")")
    p.add_argument("--snap-only", choices=("arm", "hand"), default=None, help="snap only these actions' means")
    p.add_argument("--teacher-takes", choices=("arm", "hand", "all"), default=None,
                   help="act with the teacher's action means for these actions (the student's for the rest; all: the "
                        "teacher acts, the student steps along)")
    p.add_argument("--teacher-within", type=float, default=None,
                   help="m; with --teacher-takes, only where the object is this near the palm")
    p.add_argument("--teacher-beyond", type=float, default=None,
                   help="m; with --teacher-takes, only where the object is at least this far from the palm")
    p.add_argument("--teacher-when", choices=("always", "thrown", "waiting"), default="always",
                   help="with --teacher-takes, only once the object is thrown, or only in the wait before the throw")
    p.add_argument("--rollouts", type=int, default=100, help="of StudentCfg.horizon steps each")
    p.add_argument("--worlds", type=int, default=64)
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="a JSON file for the counts")
    args = p.parse_args(argv)
    if args.action_std is not None:
        if not args.action_std > 0:
            p.error(f"--action-std must be > 0 (a std, action units), got {args.action_std!r}")
        args.noise = True
    if args.snap_only and args.snap is None:
        p.error("--snap-only needs --snap")
    if args.snap is not None and not 0 < args.snap <= 1:
        p.error(f"--snap must be in (0, 1] (action units), got {args.snap!r}")
    for flag, dist in (("--teacher-within", args.teacher_within), ("--teacher-beyond", args.teacher_beyond)):
        if dist is not None and (args.teacher_takes is None or not dist > 0):
            p.error(f"{flag} needs --teacher-takes and a distance > 0 (m)")
    if args.teacher_when != "always" and args.teacher_takes is None:
        p.error("--teacher-when needs --teacher-takes")
    if args.teacher_within is not None and args.teacher_beyond is not None:
        p.error("give --teacher-within or --teacher-beyond, not both")
    if args.teacher_takes and args.snap is not None:
        p.error("--teacher-takes and --snap are separate diagnoses: give one")
    if args.rollouts <= WARMUP_ROLLOUTS:
        p.error(f"--rollouts must exceed the {WARMUP_ROLLOUTS} warm-up rollouts that are not counted")
    for path in (args.checkpoint, args.teacher):
        if not os.path.isfile(path):
            p.error(f"no such checkpoint: {path}")

    import warp as wp
    wp.config.enable_backward = False
    import scene
    import train_student as ts
    from evaluate import wilson
    from models import dataclass_from_dict, load_policy

    saved = torch.load(args.checkpoint, weights_only=True, map_location="cpu")
    cfg = dataclass_from_dict(ts.StudentCfg, saved.get("config", {}))
    cfg = dataclasses.replace(cfg, device=args.device, num_envs=args.worlds, num_minibatches=1, teacher=args.teacher,
                              action_noise=args.noise, seed=args.seed,
                              action_std=args.action_std if args.action_std is not None else cfg.action_std)
    torch.manual_seed(args.seed)  # the noise's draws (collect takes them from torch's global stream)
    teacher, payload = ts.load_teacher(cfg.teacher, args.device)
    cfg = ts.fill_from_teacher(cfg, payload)
    env = ts.make_env(cfg, payload)
    student, _ = load_policy(args.checkpoint, args.device, "student")
    student.eval()
    if args.snap is not None:
        student = SnappedStudent(student, args.snap, scene.ACTION_GROUPS.get(args.snap_only, slice(None)))
    if args.teacher_takes:
        teacher = RecordingTeacher(teacher)
        columns = scene.ACTION_GROUPS.get(args.teacher_takes, slice(None))
        student = TeacherPartStudent(student, teacher, columns, env, args.teacher_within, args.teacher_beyond,
                                     args.teacher_when)
    buf = ts.make_buffer(cfg, env, student)
    n = cfg.num_envs
    cursor = {"obs": env.reset(), "h_student": student.initial_hidden(n, args.device),
              "h_teacher": teacher.initial_hidden(n, args.device),
              "starts": torch.ones(n, dtype=torch.bool, device=args.device)}
    caught = episodes = 0.0
    from tqdm import tqdm
    bar = tqdm(range(args.rollouts), unit="rollout")
    t0 = time.time()
    for r in bar:
        cursor, roll = ts.collect(env, student, teacher, buf, cursor, cfg)
        if r >= WARMUP_ROLLOUTS:
            caught, episodes = caught + float(roll["success"]), episodes + float(roll["episodes"])
        bar.set_postfix(caught=f"{caught / max(episodes, 1):.3f}", episodes=int(episodes))
    lo, hi = wilson(int(caught), int(episodes)) or (math.nan, math.nan)
    noise_std = (torch.exp(student.log_std).mean().item() if cfg.action_std is None else cfg.action_std) \
        if args.noise else 0.0
    result = {"checkpoint": args.checkpoint, "noise": args.noise, "noise_std_mean": noise_std, "snap": args.snap,
              "snap_only": args.snap_only, "teacher_takes": args.teacher_takes, "teacher_within_m": args.teacher_within,
              "teacher_beyond_m": args.teacher_beyond, "teacher_when": args.teacher_when,
              "worlds": n, "rollouts": args.rollouts, "caught": caught,
              "episodes": episodes, "success_rate": caught / episodes if episodes else math.nan, "wilson95": [lo, hi],
              "wall_s": time.time() - t0, "device": args.device}
    snapped = '' if args.snap is None else f", {args.snap_only or 'all'} means snapped past {args.snap:.2f}"
    if args.teacher_takes:
        snapped += f", the teacher's {args.teacher_takes}" + \
            ("" if args.teacher_within is None else f" within {args.teacher_within:g} m of the palm") + \
            ("" if args.teacher_beyond is None else f" from {args.teacher_beyond:g} m of the palm out") + \
            ("" if args.teacher_when == "always" else f", {args.teacher_when} steps only")
    print(f"{'noisy (sigma %.3f)' % noise_std if args.noise else 'deterministic'}{snapped}: {int(caught)} of "
          f"{int(episodes)} episodes caught, {100 * result['success_rate']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
    return result


if __name__ == "__main__":
    main()
