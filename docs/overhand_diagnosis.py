"""What limits the teacher. Why overhand throws from the palm-down start were not learned: the throws' arrival angles,
and a teacher replayed on them (in the overhand start pose it was trained in); the search behind today's palm-forward
overhand start pose; the reach-in-time budget of the throws; what a scripted hand catches of lobs into the palm.

Run from the repository root (CPU is enough, about 3 minutes with a warm kernel cache):
    python docs/overhand_diagnosis.py [--checkpoint checkpoints/teacher.pt] [--worlds 32] [--steps 300]
    python docs/overhand_diagnosis.py --pose-search   # a start pose with the palm toward the thrower (scene.py's)
    python docs/overhand_diagnosis.py --scripted-catch  # ... and whether a scripted closing hand catches in it
    python docs/overhand_diagnosis.py --throws  # the throw statistics, the reach-in-time budget, the basket turn (~30 s)
    python docs/overhand_diagnosis.py --palm-lobs  # scripted catches of lobs into the palm-up hand (~90 s)
    python docs/overhand_diagnosis.py --palm-lobs --scales 0.8 1.5 1.65 --physics-of checkpoints/teacher.pt
        # ... at other sizes, in the physics the teacher trained in (its saved contact rules), object by object
    python docs/overhand_diagnosis.py --palm-lobs --scales 1.5 1.65 --grasps 16 --physics-of checkpoints/teacher.pt
        # ... sixteen closing hand poses each: does any hold the largest variants?

Prints, for throw stages 0, 0.3 and 1, the quantiles of the sampled throws (start height, speed, flight time, vertical
speed and descent angle on arrival at the target); then, for each mode on the curriculum's first stage (ball and
cuboid, the easiest throws: what the overhand curriculum has trained on all along), the teacher's successes and how
close the object came to the palm centre. --pose-search instead looks for arm joint angles (within the limits, by
Newton's forward kinematics: random starts, then a shrinking random walk) that put the palm centre at (0.30, 0, 0.42) m
facing the thrower (+x) with the fingers up: the human overhand catch, one candidate for the overhand mode.
--scripted-catch throws a ball flat at that palm (8 worlds, four throw variants) and closes the hand once the ball is
near, the script that catches palm-up lobs in tests/test_env.py.
"""
import argparse
import math
import os
import sys

import newton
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


def reach_budget(env: CatchEnv, draws: int = 20000) -> None:
    """An upper bound on success from reach and latency alone: the share of throws whose target a palm moving
    straight at a constant speed reaches from its start pose in the flight time left once the (mean) latency is
    spent. Each mode's own palm start. The latency counts whole: the policy sees the throw's velocity only then."""
    cfg = env.cfg
    latency = env.control_dt * (sum(cfg.obs_latency_steps) + sum(cfg.action_latency_steps)) / 2  # s, mean
    palms = {}
    for mode in (0.0, 1.0):  # each start pose's palm centre, by forward kinematics (no start-pose noise)
        env.cfg.overhand_share, env.cfg.noise_start_pose = mode, 0.0
        env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))
        palms[mode] = env.frames()[0][0].clone()
    speeds = (0.5, 1.0, 1.5)  # m/s of the palm; the xArm6's published top tool speed is 1 m/s
    print(f"reach in time: share of throws whose target a palm at v m/s reaches within the flight time minus the mean "
          f"latency ({latency * 1000:.0f} ms), or that arrive within 5 cm of it")
    for stage in (0.0, 0.3, 0.6, 1.0):
        start, vel, _, target = (torch.cat(x) for x in zip(*[env._sample_tosses(env.num_envs, stage)
                                                             for _ in range(draws // env.num_envs)]))
        flight = env._flight_time(start, vel, target)
        left = (flight - latency).clamp_min(0.0)
        cells = []
        for mode, name in ((0.0, "underhand"), (1.0, "overhand")):
            dist = (target - palms[mode]).norm(dim=1)
            shares = "/".join(f"{((dist <= v * left) | (dist < 0.05)).float().mean():.2f}" for v in speeds)
            cells.append(f"{name} distance {quantiles(dist)} m, reachable at {'/'.join(map(str, speeds))} m/s {shares}")
        print(f"  stage {stage}: " + "; ".join(cells))


def basket_turn(env: CatchEnv, up: float = 0.95) -> None:
    """How fast each overhand start pose can become a palm-up basket: for each arm joint alone, the smallest turn
    (0.1 rad steps, forward kinematics) that tips the palm normal to z >= `up`, the time it takes at that joint's
    published speed limit, and how far it moves the palm; then the whole move to the underhand start pose."""
    import newton

    import scene

    speed = env.joint_speed[:6]
    latency = env.control_dt * (sum(env.cfg.obs_latency_steps) + sum(env.cfg.action_latency_steps)) / 2

    def palm_at(q):
        env.q[0, :6] = torch.as_tensor(q, dtype=torch.float32)
        newton.eval_fk(env.scene.model, env.physics.state_0.joint_q, env.physics.state_0.joint_qd, env.physics.state_0)
        palm_pos, normal = env.frames()[:2]
        return palm_pos[0].clone(), float(normal[0, 2])

    print(f"palm-up basket (palm normal z >= {up}) from each overhand start by one arm joint's turn, at its speed limit "
          f"({float(speed.max()):.2f} rad/s), after the mean latency ({latency * 1000:.0f} ms):")
    for name, home in (("palm_forward", scene.ARM_HOME_OVERHAND), ("palm_down", scene.ARM_HOME_PALM_DOWN)):
        start_palm, _ = palm_at(home)
        cells, fastest = [], math.inf
        for joint in range(6):
            for turn in sorted((0.1 * k for k in range(-31, 32)), key=abs):
                q = list(home)
                q[joint] += turn
                palm, normal_z = palm_at(q)
                if normal_z >= up:
                    fastest = min(fastest, abs(turn) / float(speed[joint]))
                    cells.append(f"joint {joint + 1} {turn:+.1f} rad in {abs(turn) / float(speed[joint]):.2f} s, palm "
                                 f"moved {float((palm - start_palm).norm()) * 100:.0f} cm")
                    break
        to_underhand = float(((torch.tensor(scene.ARM_HOME_UNDERHAND) - torch.tensor(home)).abs() / speed).max())
        print(f"  {name}: " + ("; ".join(cells) or "no single joint does it") +
              f"; all joints to the underhand start pose: {to_underhand:.2f} s")
        ready = latency + fastest  # s after launch: the earliest a basket exists
        shares = []
        for stage in (0.0, 0.3, 0.6, 1.0):
            start, vel, _, target = (torch.cat(x) for x in zip(*[env._sample_tosses(env.num_envs, stage)
                                                                 for _ in range(4096 // env.num_envs)]))
            shares.append(f"stage {stage}: {(env._flight_time(start, vel, target) > ready).float().mean():.0%}")
        print(f"    throws still in the air when that basket exists ({ready:.2f} s after launch): " + ", ".join(shares))


def replay(checkpoint: str, overhand_share: float, worlds: int, steps: int) -> None:
    # thresholds above 1 hold both curricula at their start: stage 0, ball and cuboid
    policy = load_teacher(checkpoint, "cpu")
    cfg = CatchEnvCfg(seed=5, overhand_share=overhand_share, throw_success_threshold=2.0, objects_start=2,
                      object_success_threshold=2.0, **policy.env_overrides())  # the start pose it was trained in
    env = CatchEnv(worlds, "cpu", cfg)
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


def pose_search(worlds: int = 64, restarts: int = 4, steps: int = 120) -> None:
    env = CatchEnv(worlds, "cpu", CatchEnvCfg(seed=0))
    model, state = env.scene.model, env.physics.state_0
    lo, hi = env.joint_lower[:6], env.joint_upper[:6]
    want_pos = torch.tensor([0.30, 0.0, 0.42])  # m, in the reach box, near the palm-down pose's (0.29, 0, 0.45)
    want_normal, want_fingers = torch.tensor([1.0, 0, 0]), torch.tensor([0, 0, 1.0])  # toward the thrower; up

    def pose_error(arm_q):  # (worlds, 6) -> m of palm-centre error + 0.3 x (1 - cos) of each direction
        env.q[:, :6], env.q[:, 6:22] = arm_q, 0.0
        newton.eval_fk(model, state.joint_q, state.joint_qd, state)
        palm_pos, normal, tips, _, _, _ = env.frames()
        fingers = torch.nn.functional.normalize(tips.mean(1) - palm_pos, dim=-1)
        err = ((palm_pos - want_pos).norm(dim=-1) + 0.3 * (1 - normal @ want_normal)
               + 0.3 * (1 - fingers @ want_fingers))
        return err, palm_pos, normal, fingers

    g = torch.Generator().manual_seed(0)
    best = (math.inf, None)
    for _ in range(restarts):
        q = lo + (hi - lo) * torch.rand(worlds, 6, generator=g)
        err, _, _, _ = pose_error(q)
        q, e, sigma = q[int(err.argmin())].clone(), float(err.min()), 0.4
        for _ in range(steps):
            trial = (q + sigma * torch.randn(worlds, 6, generator=g)).clamp(lo, hi)
            trial[0] = q
            err, _, _, _ = pose_error(trial)
            if float(err.min()) < e - 1e-6:
                q, e = trial[int(err.argmin())].clone(), float(err.min())
            else:
                sigma = max(0.9 * sigma, 0.003)
        best = min(best, (e, q), key=lambda b: b[0])
    e, q = best
    _, palm_pos, normal, fingers = pose_error(q.repeat(worlds, 1))
    r = lambda t: [round(v, 3) for v in t.tolist()]  # noqa: E731
    print(f"palm toward the thrower, fingers up: arm q {r(q)} rad, error {e:.4f}; palm centre {r(palm_pos[0])} m, "
          f"normal {r(normal[0])}, fingers {r(fingers[0])}")


def scripted_catch(worlds: int = 8) -> None:
    import json
    import tempfile

    import scene
    from env import load_tosses

    # the palm-forward start pose (scene.ARM_HOME_OVERHAND): --pose-search's result, joint 6 taken 2 pi up
    env = CatchEnv(worlds, "cpu", CatchEnvCfg(seed=0, noise_start_pose=0.0, overhand_share=1.0,
                                              overhand_pose="palm_forward"))
    env._begin_wait(torch.ones(worlds, dtype=torch.bool))  # every robot at that pose
    palm_pos, normal, *_ = env.frames()
    open_a, closed_a = env.hand_action_for(scene.HAND_OPEN), env.hand_action_for(scene.HAND_CLOSED)
    gravity = torch.tensor([0.0, 0.0, -9.81])
    target = palm_pos[0] + 0.05 * normal[0]  # just in front of the palm face
    for flight, scale, close_radius in ((0.3, 1.0, 0.09), (0.5, 1.0, 0.09), (0.3, 1.0, 0.12), (0.4, 1.3, 0.10)):
        tosses = []
        for i in range(worlds):  # from 0.60-0.95 m in front, level with the target
            start = target + torch.tensor([0.6 + 0.05 * i, 0.0, 0.0])
            vel = (target - start - 0.5 * gravity * flight**2) / flight
            tosses.append({"object": "ball", "scale": scale, "mode": "overhand", "start": start.tolist(),
                           "velocity": vel.tolist(), "spin": [0, 0, 0], "target": target.tolist()})
        with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
            json.dump({"tosses": tosses}, f)
        env.toss_list = load_tosses(f.name, env.object_names, env.cfg.object_scales)
        os.unlink(f.name)
        env._begin_wait(torch.ones(worlds, dtype=torch.bool))
        outcome = torch.full((worlds,), -1)
        for _ in range(env.max_episode_steps + 2 * env.cfg.refresh_every):
            palm, _, _, obj, _, _ = env.frames()
            near = ((obj - palm).norm(dim=-1) < close_radius) & ~env.waiting
            action = torch.zeros(worlds, env.num_actions)
            action[:, 6:] = torch.where(near.unsqueeze(-1), closed_a, open_a)
            _, _, done, info = env.step(action)
            first = done & (outcome < 0)
            outcome[first] = info["success"][first].long()
            if (outcome >= 0).all():
                break
        print(f"  flight {flight} s ({vel.norm():.2f} m/s from the farthest start), ball x{scale}, closing within "
              f"{close_radius} m: caught {int((outcome == 1).sum())} of {worlds}")


def palm_lobs(solver_iterations: int | None = None, ls_iterations: int | None = None,
              scales: tuple[float, ...] = (1.0, 1.3), physics_of: str | None = None, lobs: int = 1,
              grasps: int = 0, friction: float | None = None) -> None:
    """Every training object at each of `scales` lobbed into the palm-up hand of the underhand start pose (0.6 s
    from 0.9 m in front, 0.6 m above, 2.45 m/s), the arm held still, the hand closed by three scripts: on the true
    distance, on the delayed observation as it is, and on the delayed observation carried forward over its latency
    (evaluate.py's --policy scripted). What the physics allows, and what the latency costs a catcher that ignores it.
    physics_of: a teacher checkpoint whose trained physics (contact rules, step) the env takes, as evaluate.py does;
    None: today's CatchEnvCfg. lobs: lobs per object and scale, the first at the target, the others aimed 2 cm off
    it in the palm's plane, evenly round. grasps > 0: a search instead, `grasps` centre lobs of each object and
    scale, each closing to its own hand pose (the first the closed hand, the others each joint a random share,
    0.3-1.5, of the way from the open hand to the closed one, clamped to the joint range), on the true distance only:
    is there a pose of this hand that holds the object? friction: the objects' mu (replayed tosses run on the
    nominal physics, scene.OBJECT_MU 0.8, whatever object_friction_range says): does a slippery object slip out of
    a hand that closes on it, or is what slips out of the teacher's hand its grasp?"""
    import collections
    import dataclasses
    import json
    import tempfile

    import evaluate as ev
    import scene
    from env import load_tosses

    solver = {k: v for k, v in (("solver_iterations", solver_iterations), ("ls_iterations", ls_iterations)) if v}
    if friction is not None:
        scene.OBJECT_MU = friction  # read when the env builds its shapes and at every replayed toss
        print(f"  object friction mu {friction:g} (the contact rule decides how it meets the hand's)")
    cfg = CatchEnvCfg()
    if physics_of:
        cfg = ev.make_env_cfg(ev.EvalArgs(device="cpu", bench_tosses="none"), "train", policy=load_teacher(physics_of, "cpu"))
        print(f"  the physics {physics_of} trained in: object friction rule {cfg.object_friction_rule!r}, "
              f"contact softness {cfg.object_solref!r}, {cfg.substeps} substeps")
    cfg = dataclasses.replace(cfg, seed=0, noise_start_pose=0.0, overhand_share=0.0, **solver)
    reps = grasps or lobs  # worlds per object and scale
    num_objects = len(scene.load_objects(cfg.manifest, cfg.split)[0])
    worlds = num_objects * len(scales) * reps
    env = CatchEnv(worlds, "cpu", cfg)
    print(f"  solver iterations {env.cfg.solver_iterations}, line-search iterations {env.cfg.ls_iterations}")
    env._begin_wait(torch.ones(worlds, dtype=torch.bool))
    centre = env.frames()[0][0] + torch.tensor([0.0, 0.0, 0.06])  # 6 cm above the palm centre
    tosses = []
    for scale in scales:  # world order: scale, then lob, then object
        for k in range(reps):
            angle = 2 * math.pi * (k - 1) / max(1, lobs - 1)
            target = centre + (0.02 * torch.tensor([math.cos(angle), math.sin(angle), 0.0]) if k and not grasps else 0.0)
            start, flight = target + torch.tensor([0.9, 0.0, 0.6]), 0.6
            vel = (target - start - 0.5 * torch.tensor([0.0, 0.0, -9.81]) * flight**2) / flight
            tosses += [{"object": name, "scale": scale, "mode": "underhand", "start": start.tolist(),
                        "velocity": vel.tolist(), "spin": [0, 0, 0], "target": target.tolist()}
                       for name in env.object_names]
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump({"tosses": tosses}, f)
    env.toss_list = load_tosses(f.name, env.object_names, env.cfg.object_scales)
    env.cfg.toss_file = f.name
    os.unlink(f.name)
    open_a, closed_a = env.hand_action_for(scene.HAND_OPEN), env.hand_action_for(scene.HAND_CLOSED)
    closed_w = closed_a.expand(worlds, -1).clone()  # each world's closing pose
    if grasps:
        share = 0.3 + 1.2 * torch.rand(worlds, closed_a.numel(), generator=torch.Generator().manual_seed(0))
        searched = ((torch.arange(worlds) // num_objects) % reps > 0).unsqueeze(-1)
        closed_w = torch.where(searched, (open_a + share * (closed_a - open_a)).clamp(-1.0, 1.0), closed_w)

    def closer(rel_of):  # close the hand while rel_of(obs, env) is within 15 cm (no memory)
        def policy(obs, env, starts):
            near = (rel_of(obs, env).norm(dim=-1) < 0.15) & ~env.waiting
            action = torch.zeros(env.num_envs, env.num_actions)
            action[:, 6:] = torch.where(near.unsqueeze(-1), closed_w, open_a)
            return action
        return policy

    def true_rel(obs, env):
        palm_pos, _, _, obj_pos, _, _ = env.frames()
        return obj_pos - palm_pos

    scripts = [("the true distance", closer(true_rel)),
               ("the delayed observation", closer(lambda o, e: e.obs_field(o["policy"], "obj_minus_palm"))),
               ("the delayed observation carried forward (--policy scripted)", ev.ScriptedCatcher())]
    for name, policy in scripts[:1] if grasps else scripts:
        rec, _ = ev.run_tosses(policy, env, progress=False)
        per_toss = ev.classify(rec, env.hold_steps).tolist()
        outcomes = collections.Counter(per_toss)
        print(f"  closing on {name}: caught {outcomes.pop('success', 0)} of {worlds}; failures {dict(outcomes)}")
        n = num_objects
        for k, scale in enumerate(scales):  # the tosses run scale by scale, then lob by lob over every object in order
            block = per_toss[k * n * reps:(k + 1) * n * reps]
            if reps == 1:
                missed = [f"{obj} ({out})" for obj, out in zip(env.object_names, block) if out != "success"]
                print(f"    x{scale:g}: caught {n - len(missed)} of {n}" + (f"; not: {', '.join(missed)}" if missed else ""))
            else:
                held = [sum(block[j * n + o] == "success" for j in range(reps)) for o in range(n)]
                print(f"    x{scale:g}: caught {sum(held)} of {n * reps}; per object (of {reps}"
                      f"{' hand poses' if grasps else ''}): "
                      + ", ".join(f"{obj} {h}" for obj, h in zip(env.object_names, held)))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="checkpoints/teacher.pt")
    parser.add_argument("--worlds", type=int, default=32)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--pose-search", action="store_true", help="search a palm-toward-the-thrower start pose")
    parser.add_argument("--scripted-catch", action="store_true", help="scripted catches of flat throws in that pose")
    parser.add_argument("--throws", action="store_true", help="only the throw statistics and the reach budget")
    parser.add_argument("--palm-lobs", action="store_true", help="scripted catches of lobs into the palm-up hand")
    parser.add_argument("--solver-iterations", type=int, default=None, help="--palm-lobs with this many solver "
                        "iterations (CatchEnvCfg.solver_iterations; default the env's)")
    parser.add_argument("--ls-iterations", type=int, default=None, help="--palm-lobs line-search iterations")
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 1.3], help="--palm-lobs object scales "
                        "(each one of CatchEnvCfg.object_scales)")
    parser.add_argument("--lobs", type=int, default=1, help="--palm-lobs lobs per object and scale (the first at the "
                        "palm, the others 2 cm off it)")
    parser.add_argument("--grasps", type=int, default=0, help="--palm-lobs: a search over this many closing hand "
                        "poses per object and scale (the first the closed hand), on the centre lob")
    parser.add_argument("--physics-of", default=None, metavar="CHECKPOINT", help="--palm-lobs in the physics this "
                        "teacher trained in (evaluate.py's rule); default today's CatchEnvCfg")
    parser.add_argument("--friction", type=float, default=None, metavar="MU", help="--palm-lobs with this object "
                        "friction (default the nominal scene.OBJECT_MU, 0.8)")
    args = parser.parse_args(argv)
    if args.friction is not None and not 0.0 < args.friction <= 2.0:
        parser.error(f"--friction must lie in (0, 2], got {args.friction:g}")
    if args.friction is not None and not args.palm_lobs:
        parser.error("--friction needs --palm-lobs")
    if args.palm_lobs:
        palm_lobs(args.solver_iterations, args.ls_iterations, tuple(args.scales), args.physics_of, args.lobs,
                  args.grasps, args.friction)
        return
    if args.pose_search:
        pose_search()
        return
    if args.scripted_catch:
        scripted_catch()
        return
    throw_statistics(CatchEnv(8, "cpu", CatchEnvCfg(seed=0)))
    reach_budget(CatchEnv(8, "cpu", CatchEnvCfg(seed=0)))
    basket_turn(CatchEnv(1, "cpu", CatchEnvCfg(seed=0)))
    if args.throws:
        return
    print(f"the teacher ({args.checkpoint}) on the first curriculum stage, {args.worlds} worlds, {args.steps} steps:")
    for share in (0.0, 1.0):
        replay(args.checkpoint, share, args.worlds, args.steps)


if __name__ == "__main__":
    main()
