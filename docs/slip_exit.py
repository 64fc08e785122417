"""Where the objects the teacher loses leave its hand: the side of the hand each slipped or dropped object passes
out of the hold sphere through, in the palm's own frame, and where in the hand the objects sat before.

Why: a slip (in hand, lost before half the hold) is the largest failure class under the corrected contacts (14.5% of
the GPU sets' throws), and neither a harder squeeze (docs/hand_squeeze.py --squeeze-bias) nor more friction (object
mu 0.75-1.1: as many slips, "The friction rule at inference" in docs/benchmarks.md) holds it. Which way the objects
go says which part of the hand fails to hold them: out past the fingertips (the fingers do not wrap it), off the palm
face (pushed or bounced out), the thumb's side (the thumb's axial joint sits at its open bound on 91% of in-hand
steps), or the side without a thumb.

    python docs/slip_exit.py --checkpoint checkpoints/teacher.pt --device cpu --num-envs 64 \\
        --episodes-per-object 48 --bench-tosses none --paired-tosses --out /tmp/exit   # any evaluate.py flags

The palm frame (the palm link's, at the palm centre): +z the palm normal (out of the face), +x along the fingers,
-y the thumb's side (the thumb's base sits at y = -56 mm, the index finger's at -45, the ring finger's at +45). The
exit side is the dominant axis of the object's offset from the palm centre on the first step it is out of the hold
radius (env.held_steps back to 0 within the same episode), the last such exit of its episode; "with gravity" counts
the exits whose last step's motion points within 60 degrees of gravity as the palm sees it. Before that, each
outcome's mean offset over its first in-hand steps (the steps a slip has too, as docs/hand_squeeze.py splits them).
Printed per run of episodes, overhand and underhand apart (the palm meets gravity differently in each). CPU, minutes.
"""
import itertools
import math
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import evaluate as ev  # noqa: E402
import hand_squeeze as hs  # noqa: E402
from env import quat_rotate  # noqa: E402

# the dominant axis of an offset in the palm frame, and its sign -> a side of the hand
SIDES = ("palm face (+z)", "behind the palm (-z)", "past the fingertips (+x)", "the wrist (-x)",
         "thumb side (-y)", "ring side (+y)")
LOST = ("slipped", "dropped_during_hold")
GRAVITY_COS = 0.5  # cos 60 deg


def modes(records: dict) -> tuple:
    """(name, record mask) of each throw mode, as evaluate.py's per_mode table splits them (mode 1: overhand)."""
    return ("overhand", records["mode"] >= 0.5), ("underhand", records["mode"] < 0.5)


def palm_frame(palm_quat: torch.Tensor, world_vec: torch.Tensor) -> torch.Tensor:
    """World-frame vectors (..., 3) in the frame of the palm whose orientation is palm_quat (..., 4; x, y, z, w)."""
    conjugate = torch.cat([-palm_quat[..., :3], palm_quat[..., 3:]], dim=-1)
    return quat_rotate(conjugate, world_vec)


def exit_side(offset: torch.Tensor) -> torch.Tensor:
    """Offsets (..., 3) in the palm frame -> index into SIDES: the axis of the largest |component|, by its sign."""
    axis = offset.abs().argmax(-1)  # 0 x, 1 y, 2 z
    negative = offset.gather(-1, axis.unsqueeze(-1)).squeeze(-1) < 0
    # SIDES lists each axis's pair as (+z, -z), (+x, -x), (-y, +y): the first of x's pair is 2, y's 4, z's 0, and
    # the second of the pair is the negative half for x and z, the positive half for y
    first = torch.tensor([2, 4, 0], device=offset.device)[axis]
    flip = torch.where(axis == 1, ~negative, negative)
    return first + flip.long()


def last_exits(in_hand: torch.Tensor, episode: torch.Tensor) -> torch.Tensor:
    """in_hand and episode (steps, worlds) -> (worlds, episodes) of the step each episode's object last left the hand
    (out of it on that step, in it on the step before, the same episode on both), -1 where it never did."""
    worlds = in_hand.shape[1]
    width = max(int(episode.max()) + 1, 1) if episode.numel() else 1
    left = torch.zeros_like(in_hand)
    left[1:] = in_hand[:-1] & ~in_hand[1:] & (episode[1:] == episode[:-1]) & (episode[1:] >= 0)
    t, w = torch.nonzero(left, as_tuple=True)
    last = torch.full((worlds * width,), -1, dtype=torch.long)
    last.scatter_reduce_(0, w * width + episode[t, w], t, reduce="amax")
    return last.view(worlds, width)


def exit_table(in_hand: torch.Tensor, episode: torch.Tensor, offsets: torch.Tensor, gravity: torch.Tensor,
               records: dict, hold_steps: int) -> dict:
    """Per mode ("overhand", "underhand") and lost outcome: how many episodes, how many left through each of SIDES,
    how many moved with gravity as they left, and how many were never seen to leave (their episode ended in hand)."""
    outcome = ev.classify(records, hold_steps)
    last = last_exits(in_hand, episode)
    table = {}
    for mode_name, is_mode in modes(records):
        for name in LOST:
            rows = np.nonzero(is_mode & (outcome == name))[0]
            entry = {"episodes": int(len(rows)), "sides": dict.fromkeys(SIDES, 0), "with_gravity": 0, "no_exit": 0}
            for r in rows:  # a few hundred lost episodes: a diagnosis after the run, not the step
                w, e = int(records["world"][r]), int(records["world_episode"][r])
                t = int(last[w, e]) if e < last.shape[1] else -1
                if t < 1:
                    entry["no_exit"] += 1
                    continue
                entry["sides"][SIDES[int(exit_side(offsets[t, w]))]] += 1
                motion = offsets[t, w] - offsets[t - 1, w]
                cos = torch.dot(motion, gravity[t, w]) / (motion.norm() * gravity[t, w].norm()).clamp_min(1e-9)
                entry["with_gravity"] += int(cos > GRAVITY_COS)
            table[f"{mode_name} {name}"] = entry
    return table


SIZES = (("x0.8-1.0", lambda scale: scale <= 1.0 + 1e-6), ("x1.15-1.65", lambda scale: scale > 1.0 + 1e-6))


def sitting(in_hand: torch.Tensor, episode: torch.Tensor, offsets: torch.Tensor, records: dict, hold_steps: int,
            k: int) -> dict:
    """Per mode, object size (SIZES: a larger object's centre sits further from the palm) and outcome with in-hand
    steps: the mean palm-frame offset (m) over each episode's first k in-hand steps and the number of such
    world-steps."""
    early = hs.first_in_hand(in_hand, episode, k)
    outcome = ev.classify(records, hold_steps)
    groups = list(itertools.product(modes(records), SIZES, hs.HELD_OUTCOMES))
    # each record's group index (len(groups) for an outcome without in-hand steps), then each step's
    group_of = np.full(len(outcome), len(groups))
    for i, ((_, is_mode), (_, is_size), name) in enumerate(groups):
        group_of[is_mode & is_size(records["scale"]) & (outcome == name)] = i
    label = hs.step_labels(episode, records, group_of)
    seated = {}
    for i, ((mode_name, _), (size_name, _), name) in enumerate(groups):
        chosen = offsets[early & (label == i)]
        seated[f"{mode_name} {size_name} {name}"] = {
            "steps": int(len(chosen)), "mean_offset": [float(v) for v in chosen.mean(0)] if len(chosen) else None}
    return seated


class Positions(hs.Recorded):
    """hand_squeeze's recorder (in hand, which episode) plus, before each action, the object's offset from the palm
    centre and gravity's direction, both in the palm frame."""

    def __init__(self, policy):
        super().__init__(policy)
        self.offsets, self.gravity = [], []

    def __call__(self, obs, env, starts):
        palm_pos, _, _, obj_pos, _, palm = env.frames()
        down = torch.tensor([0.0, 0.0, -1.0], device=palm.device).expand_as(palm_pos)
        self.offsets.append(palm_frame(palm[:, 3:], obj_pos - palm_pos).detach().clone())
        self.gravity.append(palm_frame(palm[:, 3:], down).detach().clone())
        return super().__call__(obs, env, starts)


def describe(table: dict, seated: dict) -> str:
    lines = []
    for key, entry in seated.items():
        if entry["steps"]:
            x, y, z = (1000 * v for v in entry["mean_offset"])
            lines.append(f"    {key}: first in-hand steps {entry['steps']}, mean offset x {x:+.0f} y {y:+.0f} z {z:+.0f} mm")
    for key, entry in table.items():
        seen = entry["episodes"] - entry["no_exit"]
        if not entry["episodes"]:
            continue
        sides = ", ".join(f"{side} {n} ({n / seen:.0%})" for side, n in entry["sides"].items() if n) if seen else "-"
        grav = f"{entry['with_gravity']} ({entry['with_gravity'] / seen:.0%})" if seen else "-"
        lines.append(f"    {key}: {entry['episodes']} episodes, left through: {sides}; with gravity {grav}; "
                     f"never seen to leave {entry['no_exit']}")
    return "\n".join(lines)


def recording(run):
    """Wrap evaluate.py's run_episodes so that each run prints where its lost objects left the hand."""
    def wrapped_run(policy, env, *args, **kwargs):
        recorded = Positions(policy)
        out = run(recorded, env, *args, **kwargs)
        in_hand, episode = torch.stack(recorded.in_hand).cpu(), torch.stack(recorded.episode).cpu()
        offsets, gravity = torch.stack(recorded.offsets).cpu(), torch.stack(recorded.gravity).cpu()
        k = math.ceil(env.hold_steps / 2) - 1
        table = exit_table(in_hand, episode, offsets, gravity, out[0], env.hold_steps)
        print(describe(table, sitting(in_hand, episode, offsets, out[0], env.hold_steps, k)), flush=True)
        return out
    return wrapped_run


def main(argv: list[str]) -> None:
    ev.run_episodes = recording(ev.run_episodes)
    ev.main(argv)


if __name__ == "__main__":
    main(sys.argv[1:])
