"""How hard the hand squeezes what it holds: its 16 joints' actuator torque on the steps the object is in the hand,
against the 0.93 N m each motor may give (the LEAP hand URDF's effort limit, the XC330's stall torque at 5 V).

Why: under the corrected contacts the slippery objects are where the teacher loses most (56% caught at mu 0.5-0.73
against 68% at 0.97-1.2), and a hand that simply closes to scene.HAND_CLOSED holds 40% of gentle lobs at mu 0.5
(docs/overhand_diagnosis.py --palm-lobs --friction 0.5). Is the grip limited by the motors (torques at the limit) or
by the position targets (a PD hand squeezes with kp x the error its target leaves, kp 3 N m/rad)?

    python docs/hand_squeeze.py --checkpoint checkpoints/teacher.pt --device cpu --num-envs 64 \\
        --episodes-per-object 16 --bench-tosses none --out /tmp/squeeze      # any evaluate.py flags
    python docs/hand_squeeze.py --palm-lobs --friction 0.5                  # the scripted closed hand, gentle lobs

Prints, per run of episodes: the in-hand world-steps, the mean |torque| of the hand's joints, the share of joint-steps
at 90% of the limit or more, and each joint's mean (scene.HAND_JOINTS' order: index, middle, ring, each MCP flexion,
MCP side, PIP, DIP; then the thumb's CMC, axial, MCP, IP). CPU, minutes.
"""
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import evaluate as ev  # noqa: E402

HAND = slice(6, 22)  # the hand's 16 actuated dofs after the arm's 6
EFFORT_LIMIT = 0.93  # N m, every LEAP joint (assets/robots/leap_hand_right.urdf)
NEAR_LIMIT = 0.9  # share of the limit counted as "at the limit"


def squeeze_stats(torques: torch.Tensor, in_hand: torch.Tensor) -> dict:
    """torques (steps, worlds, 16) N m and in_hand (steps, worlds) bool -> the in-hand steps' squeeze."""
    held = torques.abs()[in_hand]  # (in-hand world-steps, 16)
    if not len(held):
        return {"steps": 0}
    return {"steps": len(held), "mean": float(held.mean()),
            "at_limit": float((held >= NEAR_LIMIT * EFFORT_LIMIT).float().mean()),
            "per_joint": [float(v) for v in held.mean(0)]}


def describe(stats: dict) -> str:
    if not stats["steps"]:
        return "no in-hand steps"
    return (f"in-hand world-steps {stats['steps']}: |hand torque| mean {stats['mean']:.3f} N m of {EFFORT_LIMIT} "
            f"allowed; joint-steps at >= {NEAR_LIMIT:.0%} of it: {stats['at_limit']:.1%}; per joint mean "
            + " ".join(f"{v:.2f}" for v in stats["per_joint"]))


class Recorded:
    """A policy that records, before each action, the hand's torques and whether the object is in the hand; every
    other attribute is the policy's own (evaluate.py reads its last_mean)."""

    def __init__(self, policy):
        self.policy, self.torques, self.in_hand = policy, [], []

    def __call__(self, obs, env, starts):
        self.torques.append(env.actuator_force[:, HAND].detach().clone())
        self.in_hand.append((env.held_steps > 0).clone())
        return self.policy(obs, env, starts)

    def __getattr__(self, name):
        return getattr(self.policy, name)


def recording(run):
    """Wrap evaluate.py's episode runner (run_episodes or run_tosses) so that each run prints its squeeze."""
    def wrapped_run(policy, env, *args, **kwargs):
        recorded = Recorded(policy)
        out = run(recorded, env, *args, **kwargs)
        print("  " + describe(squeeze_stats(torch.stack(recorded.torques), torch.stack(recorded.in_hand))), flush=True)
        return out
    return wrapped_run


def main(argv: list[str]) -> None:
    if "--palm-lobs" in argv:  # overhand_diagnosis.py's scripted lobs, each script's run measured
        import overhand_diagnosis
        ev.run_tosses = recording(ev.run_tosses)
        overhand_diagnosis.main(argv)
    else:  # an evaluate.py run of a checkpoint
        ev.run_episodes = recording(ev.run_episodes)
        ev.main(argv)


if __name__ == "__main__":
    main(sys.argv[1:])
