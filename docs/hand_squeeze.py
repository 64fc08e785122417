"""How hard the hand squeezes what it holds: its 16 joints' actuator torque on the steps the object is in the hand,
against the 0.93 N m each motor may give (the LEAP hand URDF's effort limit, the XC330's stall torque at 5 V).

Why: under the corrected contacts the slippery objects are where the teacher loses most (56% caught at mu 0.5-0.73
against 68% at 0.97-1.2), and a hand that simply closes to scene.HAND_CLOSED holds 40% of gentle lobs at mu 0.5
(docs/overhand_diagnosis.py --palm-lobs --friction 0.5). Is the grip limited by the motors (torques at the limit) or
by the position targets (a PD hand squeezes with kp x the error its target leaves, kp 3 N m/rad)?

    python docs/hand_squeeze.py --checkpoint checkpoints/teacher.pt --device cpu --num-envs 64 \\
        --episodes-per-object 16 --bench-tosses none --out /tmp/squeeze      # any evaluate.py flags
    python docs/hand_squeeze.py --palm-lobs --friction 0.5                  # the scripted closed hand, gentle lobs
    python docs/hand_squeeze.py --squeeze-bias 0.3 --squeeze-joints all --checkpoint checkpoints/teacher.pt \\
        --device cpu --num-envs 64 --episodes-per-object 48 --bench-tosses none --paired-tosses --out /tmp/sq03

Prints, per run of episodes: the in-hand world-steps, the mean |torque| of the hand's joints, the share of joint-steps
at 90% of the limit or more, and each joint's mean (scene.HAND_JOINTS' order: index, middle, ring, each MCP flexion,
MCP side, PIP, DIP; then the thumb's CMC, axial, MCP, IP); then the same for the in-hand steps of the episodes that
ended caught, slipped and dropped in the hold (evaluate.py's classes), over all their in-hand steps and over each
episode's first in-hand steps that a slip has too (fewer than half the hold): whether the lost objects were held
more loosely from the start. Beside each: the share of the closing joints' actions at the closed bound, each joint's
mean action (after the clamp) and its share of policy means past the open bound. CPU, minutes.

--squeeze-bias B (action units; the hand's action maps [-1, 1] onto each joint's range) asks whether a harder squeeze
would hold what slips: on every step the object is in the hand (env.held_steps > 0) the policy's action on the
closing joints (--squeeze-joints: "all" of them, "fingers" without the thumb, "ring", the finger whose joints give
the least torque in hand) is raised by B before the clamp, i.e. each target moves B/2 of its joint's range further
shut. The hand's closing joints are those scene.HAND_CLOSED bends (the MCP side joints stay as the policy has
them). Run with --paired-tosses against the same command without the flag: the same throws, so docs/pool_seeds.py
--ratio gives the change throw by throw. The action reaches the hand after the env's action latency (0-1 steps), as
every action does.
"""
import math
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import evaluate as ev  # noqa: E402
import scene  # noqa: E402

HAND = slice(6, 22)  # the hand's 16 actuated dofs after the arm's 6
EFFORT_LIMIT = 0.93  # N m, every LEAP joint (assets/robots/leap_hand_right.urdf)
NEAR_LIMIT = 0.9  # share of the limit counted as "at the limit"


CLOSING = [j for j, q in enumerate(scene.HAND_CLOSED) if q > 0]  # the hand joints a grasp bends (not the MCP sides)


def squeeze_stats(torques: torch.Tensor, in_hand: torch.Tensor, actions: torch.Tensor | None = None,
                  means: torch.Tensor | None = None) -> dict:
    """torques (steps, worlds, 16) N m and in_hand (steps, worlds) bool -> the in-hand steps' squeeze; with the hand's
    actions (steps, worlds, 16, after the clamp) also the share of closing-joint actions at the closed bound (+1: the
    target at the joint's upper limit, where a bias cannot shut it further) and each joint's mean action; with the
    policy's means (the same shape, before the clamp) each joint's share of means past the open bound (< -1: there
    the training noise, std ~0.23, seldom moves the joint at all)."""
    held = torques.abs()[in_hand]  # (in-hand world-steps, 16)
    if not len(held):
        return {"steps": 0}
    stats = {"steps": len(held), "mean": float(held.mean()),
             "at_limit": float((held >= NEAR_LIMIT * EFFORT_LIMIT).float().mean()),
             "per_joint": [float(v) for v in held.mean(0)]}
    if actions is not None:
        stats["closing_at_bound"] = float((actions[in_hand][:, CLOSING] >= 0.999).float().mean())
        stats["action_per_joint"] = [float(v) for v in actions[in_hand].mean(0)]
    if means is not None:
        stats["past_open_per_joint"] = [float(v) for v in (means[in_hand] < -1.0).float().mean(0)]
    return stats


def describe(stats: dict) -> str:
    if not stats["steps"]:
        return "no in-hand steps"
    bound = (f"; closing actions at +1: {stats['closing_at_bound']:.1%}" if "closing_at_bound" in stats else "")
    text = (f"in-hand world-steps {stats['steps']}: |hand torque| mean {stats['mean']:.3f} N m of {EFFORT_LIMIT} "
            f"allowed; joint-steps at >= {NEAR_LIMIT:.0%} of it: {stats['at_limit']:.1%}{bound}; per joint mean "
            + " ".join(f"{v:.2f}" for v in stats["per_joint"]))
    if "action_per_joint" in stats:
        text += "; action per joint mean " + " ".join(f"{v:+.2f}" for v in stats["action_per_joint"])
    if "past_open_per_joint" in stats:
        text += "; means past the open bound per joint " + " ".join(f"{v:.0%}" for v in stats["past_open_per_joint"])
    return text


class Recorded:
    """A policy that records, before each action, the hand's torques, whether the object is in the hand, and which of
    its world's episodes is in progress (evaluate.py's `world_episode`: launches so far - 1, counted as evaluate.py's
    EpisodeTracker.observe counts them: a world not waiting now that was waiting, or whose episode ended, at the last
    step; `starts` is run_episodes' done of that step, all True at the first call); every other attribute is the
    policy's own (evaluate.py reads its last_mean)."""

    def __init__(self, policy):
        self.policy, self.torques, self.in_hand, self.episode, self.actions = policy, [], [], [], []
        self.means = []  # the policy's last_mean on the hand, where it keeps one (evaluate.py's policies do)
        self._waiting, self._launches = None, None

    def __call__(self, obs, env, starts):
        waiting = env.waiting.clone()
        if self._waiting is None:  # after the reset: every world not waiting was just thrown
            self._waiting, self._launches = torch.zeros_like(waiting), torch.zeros_like(waiting, dtype=torch.long)
        self._launches = self._launches + ((self._waiting | starts) & ~waiting).long()  # a world can end and be
        self._waiting = waiting  # thrown again within one step (a refresh on its last step): that is a launch too
        self.torques.append(env.actuator_force[:, HAND].detach().clone())
        self.in_hand.append((env.held_steps > 0).clone())
        self.episode.append(self._launches - 1)
        action = self.policy(obs, env, starts)
        self.actions.append(action[:, HAND].detach().clone())
        mean = getattr(self.policy, "last_mean", None)
        if isinstance(mean, torch.Tensor):
            self.means.append(mean[:, HAND].detach().clone())
        return action

    def __getattr__(self, name):
        return getattr(self.policy, name)


SQUEEZE_JOINTS = {  # which of the hand's 16 actions a squeeze raises, of the closing ones
    "all": CLOSING,
    "fingers": [j for j in CLOSING if not scene.HAND_JOINTS[j].startswith("thumb")],
    "ring": [j for j in CLOSING if scene.HAND_JOINTS[j].startswith("ring")],
}


def check_squeeze(bias: float, joints: str) -> None:
    """ValueError unless the bias and the joint group make a squeeze."""
    if joints not in SQUEEZE_JOINTS:
        raise ValueError(f"--squeeze-joints: one of {', '.join(SQUEEZE_JOINTS)}, got {joints!r}")
    if not 0.0 < bias <= 2.0:
        raise ValueError(f"--squeeze-bias: in (0, 2] action units (2 shuts a joint fully), got {bias}")


class Squeezed:
    """A policy whose hand actions on the closing joints are raised by `bias` on the steps the object is in the hand;
    every other attribute is the policy's own (last_mean stays the policy's: the clamp count is of what it learned)."""

    def __init__(self, policy, bias: float, joints: str = "all"):
        check_squeeze(bias, joints)
        self.policy, self.bias, self.joints = policy, bias, [HAND.start + j for j in SQUEEZE_JOINTS[joints]]

    def __call__(self, obs, env, starts):
        action = self.policy(obs, env, starts).clone()
        held = (env.held_steps > 0).unsqueeze(-1)
        squeezed = (action[:, self.joints] + self.bias).clamp(-1.0, 1.0)
        action[:, self.joints] = torch.where(held, squeezed, action[:, self.joints])
        return action

    def __getattr__(self, name):
        return getattr(self.policy, name)


HELD_OUTCOMES = ("success", "slipped", "dropped_during_hold")  # the outcomes with in-hand steps (ricochet: none)


def first_in_hand(in_hand: torch.Tensor, episode: torch.Tensor, k: int) -> torch.Tensor:
    """in_hand (steps, worlds) narrowed to each episode's first k in-hand steps (episode: each step's episode in its
    world, never decreasing in time)."""
    count = in_hand.long().cumsum(0)
    new_episode = torch.ones_like(in_hand)
    new_episode[1:] = episode[1:] != episode[:-1]
    # the count just before each episode's first step, carried forward (counts never fall, so a running max does it)
    before = torch.cummax(torch.where(new_episode, count - in_hand.long(), torch.zeros_like(count)), dim=0).values
    return in_hand & (count - before <= k)


def step_labels(episode: torch.Tensor, records: dict, record_codes) -> torch.Tensor:
    """Each step's code (steps, worlds): the record_codes entry (an int per record) of the record of that step's world
    and episode (joined on world and world_episode); -1 where evaluate.py counted no such episode."""
    worlds, eps = records["world"].astype(int), records["world_episode"].astype(int)
    width = max(int(episode.max()) + 1, int(eps.max()) + 1 if len(eps) else 1)
    code = torch.full((episode.shape[1], width), -1, dtype=torch.long)  # per (world, episode)
    code[torch.as_tensor(worlds), torch.as_tensor(eps)] = torch.as_tensor(record_codes, dtype=torch.long)
    world_idx = torch.arange(episode.shape[1]).expand_as(episode)
    return torch.where(episode >= 0, code[world_idx, episode.clamp_min(0)], torch.full_like(episode, -1))


def squeeze_by_outcome(torques: torch.Tensor, in_hand: torch.Tensor, episode: torch.Tensor, records: dict,
                       hold_steps: int, actions: torch.Tensor | None = None,
                       means: torch.Tensor | None = None) -> dict[str, dict]:
    """The squeeze of the in-hand steps split by how their episode ended (evaluate.classify of its record, joined on
    world and world_episode); steps of episodes evaluate.py did not count are left out."""
    outcome = ev.classify(records, hold_steps)
    label = step_labels(episode, records, [HELD_OUTCOMES.index(o) if o in HELD_OUTCOMES else len(HELD_OUTCOMES)
                                           for o in outcome])
    return {name: squeeze_stats(torques, in_hand & (label == i), actions, means)
            for i, name in enumerate(HELD_OUTCOMES)}


def recording(run, squeeze: tuple[float, str] | None = None):
    """Wrap evaluate.py's episode runner (run_episodes or run_tosses) so that each run prints its squeeze, overall
    and by how the episodes ended; with `squeeze` (bias, joints) the policy is Squeezed first."""
    def wrapped_run(policy, env, *args, **kwargs):
        recorded = Recorded(Squeezed(policy, *squeeze) if squeeze else policy)
        out = run(recorded, env, *args, **kwargs)
        torques, in_hand = torch.stack(recorded.torques).cpu(), torch.stack(recorded.in_hand).cpu()
        actions = torch.stack(recorded.actions).cpu()
        # a mean for every step, or none (a policy without last_mean)
        means = torch.stack(recorded.means).cpu() if len(recorded.means) == len(recorded.actions) else None
        print("  " + describe(squeeze_stats(torques, in_hand, actions, means)), flush=True)
        episode = torch.stack(recorded.episode).cpu()
        split = squeeze_by_outcome(torques, in_hand, episode, out[0], env.hold_steps, actions, means)
        for name, stats in split.items():
            print(f"    episodes ending {name}: " + describe(stats), flush=True)
        # the same phase for every class: the in-hand steps a slip has too (it is lost before half the hold)
        k = math.ceil(env.hold_steps / 2) - 1
        early = first_in_hand(in_hand, episode, k)
        split = squeeze_by_outcome(torques, early, episode, out[0], env.hold_steps, actions, means)
        for name, stats in split.items():
            print(f"    their first {k} in-hand steps, ending {name}: " + describe(stats), flush=True)
        return out
    return wrapped_run


def pop_squeeze(argv: list[str]) -> tuple[float, str] | None:
    """Take --squeeze-bias B and --squeeze-joints J out of argv (the rest goes to evaluate.py); None without a bias."""
    values = {}
    for flag in ("--squeeze-bias", "--squeeze-joints"):
        if flag in argv:
            i = argv.index(flag)
            if i + 1 >= len(argv):
                raise SystemExit(f"{flag} needs a value")
            values[flag] = argv.pop(i + 1)
            argv.pop(i)
    if "--squeeze-bias" not in values:
        if "--squeeze-joints" in values:
            raise SystemExit("--squeeze-joints without --squeeze-bias: give the bias too")
        return None
    try:
        bias = float(values["--squeeze-bias"])
    except ValueError:
        raise SystemExit(f"--squeeze-bias: a number, got {values['--squeeze-bias']!r}")
    joints = values.get("--squeeze-joints", "all")
    try:
        check_squeeze(bias, joints)
    except ValueError as err:
        raise SystemExit(str(err))
    return bias, joints


def main(argv: list[str]) -> None:
    squeeze = pop_squeeze(argv)
    if squeeze and "--palm-lobs" in argv:
        raise SystemExit("--squeeze-bias acts on a checkpoint's policy, not on --palm-lobs' scripted hand")
    if "--palm-lobs" in argv:  # overhand_diagnosis.py's scripted lobs, each script's run measured
        import overhand_diagnosis
        ev.run_tosses = recording(ev.run_tosses)
        overhand_diagnosis.main(argv)
    else:  # an evaluate.py run of a checkpoint
        ev.run_episodes = recording(ev.run_episodes, squeeze)
        ev.main(argv)


if __name__ == "__main__":
    main(sys.argv[1:])
