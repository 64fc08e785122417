"""How closely students' actions follow the teacher's on the same states, where the teacher's action is past the
bound [-1, 1] (the env clamps it there) and where it is inside.

Run from the repository root (CPU is enough: about 10 minutes on 2 cores for 30 rollouts of 64 worlds):
    python docs/student_action_agreement.py --students checkpoints/student.pt runs/student/checkpoint.pt
    python docs/student_action_agreement.py --students a.pt b.pt --act b.pt --rollouts 10 --worlds 16

Why: train_student.py's --label-clamp (the default from the thirty-sixth session to the thirty-ninth) has the
student imitate the teacher's action as the env applies it, clamped to [-1, 1], instead of its raw mean. A student
trained on raw means learns to push past the bound where the teacher does, so its clamped action sits on the bound;
one trained on clamped labels aims at the bound itself and, where unsure, lands inside it. The only student trained
with clamped labels (thirty-ninth session, with --action-std 0.2) caught 11.2% against the committed student's 17.3%.
This measures the mechanism (it is there, and is not most of the gap: docs/benchmarks.md, "Clamped labels and less
noise made a worse student"): every listed student reads the same observations (the env built as train_student.py
builds it, one student acting with its means, or --noise for its training noise) and keeps its own recurrent state;
the teacher labels every step. Per student and per arm/hand action it reports the mean applied error
|clamp(student) - clamp(teacher)|, split by whether the teacher's action is past the bound, and for those past it how
often the student's applied action is on the same bound (within 0.05) and how its applied action toward that bound
is spread (below 0, 0-0.5, 0.5-0.8, 0.8-0.95, at least 0.95). Every student must see the same depth image
size as the acting one.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import torch  # noqa: E402

ON_BOUND = 0.05  # action units: an applied action this close to the teacher's bound counts as on it
# where the teacher is past the bound: the student's applied action toward that bound (+1 = on it, below 0 = the
# other way), counted in these bins
TOWARD_BOUND_EDGES = (0.0, 0.5, 0.8, 0.95)
TOWARD_BOUND_LABELS = (f"<{TOWARD_BOUND_EDGES[0]:g}", *(f"{a:g}-{b:g}" for a, b in
                                                       zip(TOWARD_BOUND_EDGES, TOWARD_BOUND_EDGES[1:])),
                       f">={TOWARD_BOUND_EDGES[-1]:g}")
WARMUP_ROLLOUTS = 2  # left out: every world starts at once, before any student's state means anything


def agreement_stats(student_action: torch.Tensor, teacher_action: torch.Tensor, groups: dict) -> dict:
    """Sums over one step's worlds (so steps can be pooled): per group of action columns, the applied error inside
    and past the bound, how many entries each, and how many past-bound entries the student sits on."""
    applied_s, applied_t = student_action.clamp(-1.0, 1.0), teacher_action.clamp(-1.0, 1.0)
    err = (applied_s - applied_t).abs()
    past = teacher_action.abs() > 1.0
    on_bound = past & ((applied_s - torch.sign(teacher_action)).abs() < ON_BOUND)
    toward = applied_s * torch.sign(teacher_action)
    edges = torch.tensor(TOWARD_BOUND_EDGES, device=toward.device)
    bins = torch.bucketize(toward.contiguous(), edges, right=True)  # 0: below 0, ..., len(edges): >= the last edge
    out = {}
    for name, cols in groups.items():
        e, p, o = err[:, cols], past[:, cols], on_bound[:, cols]
        hist = torch.bincount(bins[:, cols][p], minlength=len(edges) + 1)
        out[name] = torch.cat([torch.stack([(e * ~p).sum(), (~p).sum(), (e * p).sum(), p.sum(), o.sum()]).double(),
                               hist.double()])
    return out


def summarise(sums: torch.Tensor) -> dict:
    err_in, n_in, err_past, n_past, on = sums[:5].tolist()
    return {"applied_err_inside": err_in / max(n_in, 1), "applied_err_past": err_past / max(n_past, 1),
            "past_fraction": n_past / max(n_in + n_past, 1), "on_bound_when_past": on / max(n_past, 1),
            "toward_bound_when_past": dict(zip(TOWARD_BOUND_LABELS, (sums[5:] / max(n_past, 1)).tolist())),
            "entries": int(n_in + n_past)}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--students", nargs="+", default=["checkpoints/student.pt"], help="student checkpoints to compare")
    p.add_argument("--act", default=None, help="which of them acts (default: the first)")
    p.add_argument("--teacher", default="checkpoints/teacher.pt")
    p.add_argument("--noise", action="store_true", help="the acting student adds its training noise")
    p.add_argument("--rollouts", type=int, default=30, help="of StudentCfg.horizon steps each")
    p.add_argument("--worlds", type=int, default=64)
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="a JSON file for the table")
    args = p.parse_args(argv)
    act_path = args.act or args.students[0]
    if act_path not in args.students:
        p.error(f"--act {act_path} must be one of --students")
    if args.rollouts <= WARMUP_ROLLOUTS:
        p.error(f"--rollouts must exceed the {WARMUP_ROLLOUTS} warm-up rollouts that are not counted")
    for path in [*args.students, args.teacher]:
        if not os.path.isfile(path):
            p.error(f"no such checkpoint: {path}")

    import warp as wp
    wp.config.enable_backward = False
    import scene
    import train_student as ts
    from models import dataclass_from_dict, load_policy

    configs = {path: dataclass_from_dict(ts.StudentCfg, torch.load(path, weights_only=True, map_location="cpu")
                                         .get("config", {})) for path in args.students}
    act_cfg = configs[act_path]
    for path, c in configs.items():
        if (c.depth_width, c.depth_height) != (act_cfg.depth_width, act_cfg.depth_height):
            p.error(f"{path} sees {c.depth_width}x{c.depth_height} depth, the acting {act_path} "
                    f"{act_cfg.depth_width}x{act_cfg.depth_height}: they cannot share observations")
        if c.proprio_object != act_cfg.proprio_object:  # the env appends (or not) the object's 4 numbers to proprio
            p.error(f"{path} has proprio_object {c.proprio_object!r}, the acting {act_path} "
                    f"{act_cfg.proprio_object!r}: they cannot share observations")
    cfg = dataclasses.replace(act_cfg, device=args.device, num_envs=args.worlds, teacher=args.teacher, seed=args.seed)
    torch.manual_seed(args.seed)
    teacher, payload = ts.load_teacher(cfg.teacher, args.device)
    cfg = ts.fill_from_teacher(cfg, payload)
    env = ts.make_env(cfg, payload)
    students = {path: load_policy(path, args.device, "student")[0].eval() for path in args.students}
    n, dev = cfg.num_envs, args.device
    groups = scene.ACTION_GROUPS
    scopes = ("all", "thrown")
    # on the env's device, read once at the end: no host sync in the step loop
    sums = {(path, scope, g): torch.zeros(6 + len(TOWARD_BOUND_EDGES), dtype=torch.float64, device=dev)
            for path in students for scope in scopes for g in groups}
    hidden = {path: s.initial_hidden(n, dev) for path, s in students.items()}
    h_teacher = teacher.initial_hidden(n, dev)
    obs = env.reset()
    noise_std = torch.exp(students[act_path].log_std) if act_cfg.action_std is None else act_cfg.action_std
    from tqdm import tqdm
    t0 = time.time()
    with torch.no_grad():
        for r in tqdm(range(args.rollouts), unit="rollout"):
            for _ in range(cfg.horizon):
                label, h_teacher = teacher.act_deterministic({"policy": obs["policy"], "critic": obs["critic"]},
                                                             h_teacher)
                thrown = env.obs_field(obs["policy"], "thrown")[:, 0] > 0.5
                means = {}
                for path, s in students.items():
                    means[path], _, hidden[path] = s.step(obs, hidden[path])
                    if r >= WARMUP_ROLLOUTS:
                        for scope, rows in (("all", slice(None)), ("thrown", thrown)):
                            for g, v in agreement_stats(means[path][rows], label[rows], groups).items():
                                sums[(path, scope, g)] += v
                action = means[act_path]
                if args.noise:
                    action = action + noise_std * torch.randn_like(action)
                obs, _, done, _ = env.step(action.clamp(-1.0, 1.0))
                hidden = {path: ts.reset_hidden(h, done) for path, h in hidden.items()}
                h_teacher = ts.reset_hidden(h_teacher, done)
    table = {path: {scope: {g: summarise(sums[(path, scope, g)]) for g in groups} for scope in scopes}
             for path in students}
    result = {"act": act_path, "noise": args.noise, "worlds": n, "rollouts": args.rollouts,
              "warmup_rollouts": WARMUP_ROLLOUTS, "on_bound": ON_BOUND, "device": dev, "wall_s": time.time() - t0,
              "label_clamp": {path: c.label_clamp for path, c in configs.items()},
              "action_std": {path: c.action_std for path, c in configs.items()}, "table": table}
    print(f"acting: {act_path}{' with its noise' if args.noise else ' (means)'}; {n} worlds x {args.rollouts} rollouts")
    print(f"{'student':<34} {'scope':<7} {'group':<5} {'err inside':>10} {'err past':>9} {'past':>6} {'on bound':>9}")
    for path in students:
        for scope in scopes:
            for g in groups:
                s = table[path][scope][g]
                print(f"{path[-34:]:<34} {scope:<7} {g:<5} {s['applied_err_inside']:>10.3f} "
                      f"{s['applied_err_past']:>9.3f} {s['past_fraction']:>6.1%} {s['on_bound_when_past']:>9.1%}  "
                      + " ".join(f"{k} {v:.1%}" for k, v in s["toward_bound_when_past"].items()))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
    return result


if __name__ == "__main__":
    main()
