"""Why overhand throws are not learned: the throws' arrival angles, and the committed teacher replayed on them.

Run from the repository root (CPU is enough, about 3 minutes with a warm kernel cache):
    python docs/overhand_diagnosis.py [--checkpoint checkpoints/teacher.pt] [--worlds 32] [--steps 300]

Prints, for throw stages 0, 0.3 and 1, the quantiles of the sampled throws (start height, speed, flight time, vertical
speed and descent angle on arrival at the target); then, for each mode on the curriculum's first stage (ball and
cuboid, the easiest throws: what the overhand curriculum has trained on all along), the teacher's successes and how
close the object came to the palm centre.
"""
import argparse
import os
import sys

import torch
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
wp.config.enable_backward = False

from env import CatchEnv, CatchEnvCfg  # noqa: E402
from evaluate import load_teacher  # noqa: E402


def quantiles(t: torch.Tensor) -> str:
    return "/".join(f"{v:.2f}" for v in torch.quantile(t, torch.tensor([0.1, 0.5, 0.9])).tolist())


def throw_statistics(env: CatchEnv, draws: int = 2000) -> None:
    print("throws (10th/50th/90th percentile):")
    for stage in (0.0, 0.3, 1.0):
        start, vel, _, target = (torch.cat(x) for x in zip(*[env._sample_tosses(env.num_envs, stage)
                                                             for _ in range(draws // env.num_envs)]))
        horizontal = vel[:, :2].norm(dim=1)
        flight = (target[:, :2] - start[:, :2]).norm(dim=1) / horizontal
        vz_arrival = vel[:, 2] - 9.81 * flight
        descent = torch.rad2deg(torch.atan2(-vz_arrival, horizontal))
        print(f"  stage {stage}: start height {quantiles(start[:, 2])} m, speed {quantiles(vel.norm(dim=1))} m/s, "
              f"flight {quantiles(flight)} s, vertical speed on arrival {quantiles(vz_arrival)} m/s, "
              f"descent angle {quantiles(descent)} deg, arriving level or rising (> -0.5 m/s) "
              f"{(vz_arrival > -0.5).float().mean():.1%}")


def replay(checkpoint: str, overhand_share: float, worlds: int, steps: int) -> None:
    # thresholds above 1 hold both curricula at their start: stage 0, ball and cuboid
    cfg = CatchEnvCfg(seed=5, overhand_share=overhand_share, throw_success_threshold=2.0, objects_start=2,
                      object_success_threshold=2.0)
    env = CatchEnv(worlds, "cpu", cfg)
    policy = load_teacher(checkpoint, "cpu")
    obs, starts = env.reset(), torch.ones(worlds, dtype=torch.bool)
    closest = torch.full((worlds,), float("inf"))
    episodes = []  # (success, closest approach of the object to the palm centre in m)
    for _ in range(steps):
        obs, _, done, info = env.step(policy(obs, env, starts))
        palm_pos, _, _, obj_pos, _, _ = env.frames()
        closest = torch.where(env.waiting, closest, torch.minimum(closest, (obj_pos - palm_pos).norm(dim=-1)))
        for w in done.nonzero().flatten().tolist():
            episodes.append((bool(info["success"][w]), float(closest[w])))
            closest[w] = float("inf")
        starts = done.clone()
    n = len(episodes)
    near = lambda r: sum(d < r for _, d in episodes)  # noqa: E731
    mode = "overhand" if overhand_share == 1.0 else "underhand"
    print(f"  {mode}: {n} episodes, {sum(s for s, _ in episodes)} caught; the object came within 8 cm of the palm "
          f"centre in {near(0.08)}, within 15 cm in {near(0.15)}; median closest approach "
          f"{sorted(d for _, d in episodes)[n // 2]:.3f} m")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="checkpoints/teacher.pt")
    parser.add_argument("--worlds", type=int, default=32)
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    throw_statistics(CatchEnv(8, "cpu", CatchEnvCfg(seed=0)))
    print(f"the teacher ({args.checkpoint}) on the first curriculum stage, {args.worlds} worlds, {args.steps} steps:")
    for share in (0.0, 1.0):
        replay(args.checkpoint, share, args.worlds, args.steps)


if __name__ == "__main__":
    main()
