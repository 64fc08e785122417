"""CatchEnv on the real simulator (CPU, a few worlds): throws, catches, rewards, latency, robustness.

Most tests share one 8-world env built from a user's own two-object manifest (a ball and a box in
a temporary folder), which also shows that such a manifest works like the project's own.
"""

import dataclasses
import json
import math
import os
import tempfile

import numpy as np
import pytest
import torch

import scene

NUM_WORLDS = 8


def write_user_manifest(folder):
    """A user's manifest: a 6.5 cm ball and a box, primitives only, in its own folder."""
    ball_r, box = 0.0325, (0.03, 0.035, 0.04)
    ball_m = 1100 * 4 / 3 * math.pi * ball_r**3
    box_m = 700 * 8 * box[0] * box[1] * box[2]
    objects = [
        {"name": "my_ball", "split": "train", "category": "ball", "visual_mesh": "ball.obj",
         "collision": [{"type": "sphere", "radius": ball_r, "pos": [0, 0, 0], "quat": [0, 0, 0, 1]}],
         "mass": ball_m, "com": [0, 0, 0], "inertia": (np.eye(3) * 0.4 * ball_m * ball_r**2).tolist(),
         "bbox": [ball_r] * 3, "density": 1100, "volume": 4 / 3 * math.pi * ball_r**3, "max_extent": 2 * ball_r},
        {"name": "my_box", "split": "train", "category": "cuboid", "visual_mesh": "box.obj",
         "collision": [{"type": "box", "half_extents": list(box), "pos": [0, 0, 0], "quat": [0, 0, 0, 1]}],
         "mass": box_m, "com": [0, 0, 0],
         "inertia": np.diag([box_m * (box[1]**2 + box[2]**2) / 3, box_m * (box[0]**2 + box[2]**2) / 3,
                             box_m * (box[0]**2 + box[1]**2) / 3]).tolist(),
         "bbox": list(box), "density": 700, "volume": 8 * box[0] * box[1] * box[2], "max_extent": 2 * max(box)},
    ]
    import trimesh

    trimesh.creation.icosphere(subdivisions=2, radius=ball_r).export(folder / "ball.obj")
    trimesh.creation.box(extents=[2 * b for b in box]).export(folder / "box.obj")
    path = folder / "manifest.json"
    path.write_text(json.dumps({"objects": objects, "units": "SI", "frame": "origin at the bbox centre"}))
    return str(path)


@pytest.fixture(scope="session")
def catch_env(tmp_path_factory):
    from env import CatchEnv, CatchEnvCfg

    manifest = write_user_manifest(tmp_path_factory.mktemp("user_objects"))
    cfg = CatchEnvCfg(manifest=manifest, object_scales=(1.0,), seed=1)
    env = CatchEnv(NUM_WORLDS, "cpu", cfg)
    env.reset()
    return env


def run_episode(env, policy, max_steps=None):
    """Step until every world has finished one episode; returns each world's first outcome."""
    outcome = torch.full((env.num_envs,), -1)
    for _ in range(max_steps or env.max_episode_steps + 2 * env.cfg.refresh_every):
        _, _, done, info = env.step(policy(env))
        first = done & (outcome < 0)
        outcome[first] = info["success"][first].long()
        if (outcome >= 0).all():
            break
    return outcome


def palm_tosses(env, speed_flight_s=0.45, obj="my_ball"):
    """Slow underhand lobs of the ball (or `obj`) straight into each world's palm (as a toss list)."""
    env.cfg.noise_start_pose = 0.0
    env.cfg.overhand_share = 0.0
    env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))  # every robot at its underhand start pose
    palm_pos, *_ = env.frames()
    tosses = []
    target = palm_pos[0] + torch.tensor([0.0, 0.0, 0.06])
    start = target + torch.tensor([0.45, 0.0, 0.25])
    g = torch.tensor([0.0, 0.0, -9.81])
    vel = (target - start - 0.5 * g * speed_flight_s**2) / speed_flight_s
    for _ in range(env.num_envs):
        tosses.append({"object": obj, "scale": 1.0, "mode": "underhand", "start": start.tolist(),
                       "velocity": vel.tolist(), "spin": [0, 0, 0], "target": target.tolist()})
    return tosses


def use_tosses(env, tosses, tmp_path):
    from env import load_tosses

    path = tmp_path / "tosses.json"
    path.write_text(json.dumps({"tosses": tosses}))
    env.toss_list = load_tosses(str(path), env.object_names, env.cfg.object_scales)


@pytest.fixture
def replay(catch_env, tmp_path):
    """Put the env in replay mode for one test, without noise or random start poses."""
    env = catch_env
    saved = dataclasses.replace(env.cfg)
    yield lambda tosses: use_tosses(env, tosses, tmp_path)
    env.toss_list = None
    env.cfg = saved


def test_throws_pass_within_2cm_of_their_target(catch_env, monkeypatch):
    env = catch_env
    # the robot as far out of the way as it goes: the hand and forearm behind the base. Its base,
    # shoulder and upper arm still stand beside the reach box; throws they deflect are left out.
    away = (math.pi, -1.2, -0.3, 0.0, 0.0, 0.0)
    monkeypatch.setattr(env, "arm_home_underhand", torch.tensor(away))
    monkeypatch.setattr(env, "arm_home_overhand", torch.tensor(away))
    monkeypatch.setattr(env, "throw_stage", 1.0)
    monkeypatch.setattr(env.cfg, "gravity_noise", 0.0)
    misses, total, grazed = [], 0, 0
    for _ in range(8):  # 8 rounds of 8 worlds: 64 throws over the full ranges
        env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))
        env._refresh(force=True)
        target = env.toss_target.clone()
        start_speed = env.toss_vel.norm(dim=-1)
        assert ((start_speed >= env.cfg.speed[0] - 1e-4) & (start_speed <= env.cfg.speed[1] + 1e-4)).all()
        prev = env.body_q[:, env.scene.body["object"], :3].clone()
        prev_vel = env.qd[:, 22:25].clone()
        # steps until the ballistic path reaches its target
        arrival = (target - env.toss_start)[:, :2].norm(dim=-1) / env.toss_vel[:, :2].norm(dim=-1) / env.control_dt
        steps = 0
        closest = torch.full((env.num_envs,), float("inf"))
        flying = torch.ones(env.num_envs, dtype=torch.bool)
        touched = torch.zeros(env.num_envs, dtype=torch.bool)
        for _ in range(90):
            _, _, done, _ = env.step(torch.zeros(env.num_envs, env.num_actions))
            steps += 1
            was_flying = flying.clone()
            touched |= done & (steps <= arrival.ceil())  # stopped by the robot before it got there
            flying &= ~done  # an ended world's object is parked: stop tracking it
            # the robot's base and shoulder stand next to the reach box: a throw that grazes them is not
            # free flight (seen as a velocity change other than gravity's)
            vel = env.qd[:, 22:25].clone()
            kick = (vel - prev_vel - env.gravity * env.control_dt).norm(dim=-1)
            touched |= was_flying & (kick > 0.05) & (steps <= arrival.ceil())
            prev_vel = vel
            pos = env.body_q[:, env.scene.body["object"], :3].clone()
            # closest approach of the segment prev -> pos to the target
            seg = pos - prev
            t = ((target - prev) * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-12)
            near = prev + t.clamp(0, 1).unsqueeze(-1) * seg
            closest = torch.where(flying, torch.minimum(closest, (near - target).norm(dim=-1)), closest)
            prev = pos
            if not flying.any():
                break
        total += int((~touched).sum())
        grazed += int(touched.sum())
        misses += [float(c) for c in closest[~touched] if c > 0.02]
    print(f"throws: {total} free, {grazed} deflected, misses {misses}")
    assert grazed <= 0.3 * 64, f"{grazed} of 64 throws were deflected before their closest approach"
    assert len(misses) <= 0.01 * total, f"{len(misses)} of {total} free throws missed their target by > 2 cm: {misses}"


def closing_hand(env):
    """Arm still, hand open, closed in each world whose object (true position) is within 9 cm of the palm centre."""
    palm_pos, _, _, obj_pos, _, _ = env.frames()
    near = ((obj_pos - palm_pos).norm(dim=-1) < 0.09) & ~env.waiting
    a = torch.zeros(env.num_envs, env.num_actions)
    closed_a, open_a = env.hand_action_for(scene.HAND_CLOSED), env.hand_action_for(scene.HAND_OPEN)
    a[:, 6:] = torch.where(near.unsqueeze(-1), closed_a, open_a)
    return a


def test_scripted_closing_hand_catches_and_open_hand_does_not(catch_env, replay):
    env = catch_env
    env.cfg.noise_start_pose = 0.0
    replay(palm_tosses(env))
    open_a = env.hand_action_for(scene.HAND_OPEN)

    def always_open(env):
        a = torch.zeros(env.num_envs, env.num_actions)
        a[:, 6:] = open_a
        return a

    env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))
    caught = run_episode(env, closing_hand)
    assert caught.float().mean() >= 0.75, caught
    env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))
    dropped = run_episode(env, always_open)
    assert (dropped == 0).all(), dropped


def object_hand_contacts(env, steps=40):
    """Step with the hand at rest; (mu, solref time constant in s) of every contact between the object and a robot
    shape on the way, read from MuJoCo-Warp's contact list."""
    solver = env.physics.solver
    geom_shape = solver.mjc_geom_to_newton_shape.numpy()
    shape_body = env.scene.model.shape_body.numpy() % env.scene.bodies_per_world
    obj = env.scene.body["object"]
    found = []
    for _ in range(steps):
        env.step(torch.zeros(env.num_envs, env.num_actions))
        c, n = solver.mjw_data.contact, int(solver.mjw_data.nacon.numpy()[0])
        for mu, solref, world, geoms in zip(c.friction.numpy()[:n, 0], c.solref.numpy()[:n, 0],
                                            c.worldid.numpy()[:n], c.geom.numpy()[:n]):
            bodies = {int(shape_body[geom_shape[world, g]]) for g in geoms}
            if obj in bodies and min(bodies) < obj:  # the object and a robot body (the floor's shape has none)
                found.append((float(mu), float(solref)))
    return found


def test_the_objects_friction_and_contact_softness_reach_its_contacts_with_the_hand(catch_env, replay, tmp_path):
    """CatchEnvCfg.object_friction_rule / object_solref: by default a box lobbed into the palm touches it with the
    box's own mu (the replayed tosses' nominal scene.OBJECT_MU, 0.8, below the hand's 1.0) and the authored contact
    softness; with the rules every checkpoint before them learned under, with max(hand, object) = 1.0 and, once
    the box has been switched in, the 0.0125 s mix of its default 0.02 s and the hand's 0.005 s."""
    from env import CatchEnv, CatchEnvCfg

    replay(palm_tosses(catch_env, obj="my_box"))
    catch_env._begin_wait(torch.ones(catch_env.num_envs, dtype=torch.bool))
    contacts = object_hand_contacts(catch_env)
    assert contacts, "the lobs never touched the hand"
    assert all(abs(mu - scene.OBJECT_MU) < 1e-5 for mu, _ in contacts), sorted(set(contacts))
    assert max(tc for _, tc in contacts) < 2 * catch_env.cfg.physics_dt + 1e-4, sorted(set(contacts))

    legacy = CatchEnv(2, "cpu", dataclasses.replace(catch_env.cfg, object_friction_rule="max",
                                                    object_solref="variant_default", seed=1))
    legacy.reset()
    use_tosses(legacy, palm_tosses(legacy, obj="my_box"), tmp_path)
    legacy._begin_wait(torch.ones(legacy.num_envs, dtype=torch.bool))
    contacts = object_hand_contacts(legacy)
    assert contacts, "the lobs never touched the hand"
    assert all(abs(mu - scene.ROBOT_MU) < 1e-5 for mu, _ in contacts), sorted(set(contacts))
    assert any(abs(tc - 0.0125) < 1e-4 for _, tc in contacts), sorted(set(contacts))


def test_a_solve_stopped_at_its_iteration_cap_is_counted(catch_env):
    """MuJoCo-Warp's iteration-cap printf is switched off (it flooded training logs); the per-world flag it sets in
    the OVERFLOW observable is counted instead, in info["solver_unconverged"], apart from the capacity overflows."""
    import mujoco_warp

    env = catch_env
    assert not env.physics.solver.mjw_model.opt.warn_overflow & int(mujoco_warp.OverflowType.ITERATIONS)
    env.step(torch.zeros(env.num_envs, env.num_actions))
    saved = env.overflow.clone()
    try:  # as the solver leaves it: world 1 at the iteration cap, world 2 past njmax as well
        env.overflow[:] = 0
        env.overflow[1] = int(mujoco_warp.OverflowType.ITERATIONS)
        env.overflow[2] = int(mujoco_warp.OverflowType.ITERATIONS | mujoco_warp.OverflowType.NEFC)
        info = env._post_step(torch.zeros(env.num_envs, env.num_actions))[3]
        assert int(info["solver_unconverged"]) == 2 and int(info["overflow"]) == 1
    finally:
        env.overflow.copy_(saved)


def test_reward_terms_of_known_configurations(catch_env, replay):
    env = catch_env
    replay(palm_tosses(env))
    env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))
    env._refresh(force=True)
    palm_pos, palm_normal, tip_pos, *_ = env.frames()
    # teleport world 0's object onto its palm centre, world 1's 0.3 m out along the palm normal
    env.q[0, 22:25] = palm_pos[0]
    env.q[1, 22:25] = palm_pos[1] + 0.3 * palm_normal[1]
    env.qd[:, 22:28] = 0
    import newton

    newton.eval_fk(env.scene.model, env.physics.state_0.joint_q, env.physics.state_0.joint_qd, env.physics.state_0)
    terms = env.reward_terms(torch.zeros(env.num_envs, env.num_actions))
    assert terms["obj_palm_dist"][0] < 1e-4
    assert terms["obj_palm_dist"][1] == pytest.approx(0.3, abs=1e-4)
    assert terms["palm_to_obj_perp"][1] == pytest.approx(1.0, abs=1e-4)
    assert terms["alive"].tolist() == [1.0] * env.num_envs
    assert terms["force_closure"][1] == 0.0  # nothing touches it
    assert terms["outer_hand_contact"][1] == 0.0
    from env import reward_scales

    # palm_faces_approach (ours, not Table I's) is left out unless the config gives it a scale
    assert "palm_faces_approach" not in terms and "palm_faces_approach" not in env.episode_sums
    env.reward_scales = reward_scales(dataclasses.replace(env.cfg, palm_faces_approach_scale=1.0))
    try:  # world 2's object 0.15 m out along the palm normal (half-way in the 0.3 m ramp), flying into the palm
        env.q[2, 22:25] = palm_pos[2] + 0.15 * palm_normal[2]
        env.qd[2, 22:25] = -4.0 * palm_normal[2]
        newton.eval_fk(env.scene.model, env.physics.state_0.joint_q, env.physics.state_0.joint_qd, env.physics.state_0)
        env.prev_palm_pos = palm_pos.clone()  # the palm at rest over the last control step
        terms = env.reward_terms(torch.zeros(env.num_envs, env.num_actions))
        assert terms["palm_faces_approach"][2].item() == pytest.approx(0.5, abs=1e-3)
        assert terms["palm_faces_approach"][1].item() == 0.0  # at the radius, and at rest
    finally:
        env.reward_scales = reward_scales(env.cfg)


def test_observation_latency_is_the_configured_number_of_steps(catch_env, replay):
    env = catch_env
    replay(palm_tosses(env))
    for f in dataclasses.fields(env.cfg):
        if f.name.startswith("noise_"):
            setattr(env.cfg, f.name, 0.0)
    env.cfg.obs_latency_steps = (3, 3)
    env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))
    env._refresh(force=True)
    critic = []
    for _ in range(8):
        obs, *_ = env.step(torch.zeros(env.num_envs, env.num_actions))
        critic.append(obs["critic"].clone())
        if len(critic) > 3:
            # the policy sees, noise-free, what the critic saw 3 steps ago (the phase feature aside)
            assert torch.allclose(obs["policy"][:, :-1], critic[-4][:, :-1], atol=1e-5)
            assert not torch.allclose(obs["policy"][:, :-1], critic[-1][:, :-1], atol=1e-5)


def test_palm_actions_move_the_palm_as_commanded(catch_env, monkeypatch):
    """CatchEnvCfg.arm_action="palm": the arm actions are a palm-centre velocity (m/s) and angular velocity, turned into
    joint targets by damped least squares on Newton's Jacobian."""
    env = catch_env
    monkeypatch.setattr(env.cfg, "arm_action", "palm")
    env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))
    env._refresh(force=True)  # thrown: a waiting world holds its start pose
    env.q[:, 22:25] = torch.tensor([2.0, 2.0, 2.0])  # ... but far from the arm, which nothing should push
    env.qd[:, 22:28] = 0.0
    # the Jacobian's palm-centre rows against finite differences of the forward kinematics
    J = env.palm_jacobian()[0]
    q0 = env.q[0, :6].clone()
    p0 = env.frames()[0].clone()
    import newton
    model, state = env.scene.model, env.physics.state_0
    eps = 1e-4
    for j in range(6):
        env.q[0, j] = q0[j] + eps
        newton.eval_fk(model, state.joint_q, state.joint_qd, state)
        assert torch.allclose((env.frames()[0][0] - p0[0]) / eps, J[:3, j], atol=5e-3), j
        env.q[0, j] = q0[j]
    newton.eval_fk(model, state.joint_q, state.joint_qd, state)
    # 0.36 m/s forward and sideways for 0.2 s: the palm follows within a centimetre, hardly turning (the near-singular
    # palm-forward pose turns most, ~6 deg: CatchEnvCfg.ik_rotation_weight)
    v = torch.tensor([0.3, -0.2, 0.0])
    action = torch.zeros(env.num_envs, env.num_actions)
    action[:, 6:] = env.hand_action_for(scene.HAND_OPEN)
    action[:, :3] = v / env.cfg.palm_speed
    start, normal = env.frames()[0].clone(), env.frames()[1].clone()
    steps = 10
    for _ in range(steps):
        env.step(action)
    for _ in range(8):  # the arm catches up with its targets
        env.step(torch.cat([torch.zeros(env.num_envs, 6), action[:, 6:]], 1))
    palm, now_normal = env.frames()[0], env.frames()[1]
    moved = palm - start
    expect = v * steps * env.control_dt
    alive = ~env.waiting
    assert alive.sum() >= 4
    assert ((moved - expect).norm(dim=-1)[alive] < 0.01).all(), (moved[alive], expect)
    assert ((now_normal * normal).sum(-1)[alive] > math.cos(math.radians(8))).all()


def test_nan_world_is_reset_alone_and_counted(catch_env):
    env = catch_env
    env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))
    env._refresh(force=True)
    for _ in range(3):
        env.step(torch.zeros(env.num_envs, env.num_actions))
    before = env.q.clone()
    steps_before = env.episode_step.clone()
    env.qd[2, 3] = float("nan")
    _, reward, done, info = env.step(torch.zeros(env.num_envs, env.num_actions))
    assert int(info["blowups"]) == 1
    from env import BLOWUP_CAUSES
    assert dict(zip(BLOWUP_CAUSES, info["blowup_causes"].tolist())) == {  # and why: its state went non-finite
        "nonfinite": 1, "arm_joint_speed": 0, "hand_joint_speed": 0, "object_speed": 0, "object_spin": 0}
    assert bool(done[2]) and not done[[0, 1, 3, 4, 5, 6, 7]].any()
    assert torch.isfinite(env.q).all() and torch.isfinite(env.qd).all() and torch.isfinite(reward).all()
    others = [0, 1, 3, 4, 5, 6, 7]
    assert (env.episode_step[others] == steps_before[others] + 1).all()
    assert (env.q[others, :6] - before[others, :6]).abs().max() < 0.2  # they carried on from where they were


def test_a_blowup_is_put_down_to_its_cause(catch_env, monkeypatch):
    """With the joint-speed limit at ~0 rad/s and every finger closing, every world blows up and each is put down
    to a hand joint (and to no object cause, nor to a non-finite state)."""
    env = catch_env
    from env import BLOWUP_CAUSES
    env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))
    env._refresh(force=True)
    env.step(torch.zeros(env.num_envs, env.num_actions))
    monkeypatch.setattr(env.cfg, "blowup_speed", 1e-6)  # rad/s: any joint in motion is "too fast"
    monkeypatch.setattr(env.cfg, "blowup_object_speed", 1e9)
    monkeypatch.setattr(env.cfg, "blowup_object_spin", 1e9)
    action = torch.zeros(env.num_envs, env.num_actions)
    action[:, 6:] = 1.0  # every finger closes
    _, _, done, info = env.step(action)
    causes = dict(zip(BLOWUP_CAUSES, info["blowup_causes"].tolist()))
    assert causes["hand_joint_speed"] == env.num_envs == int(info["blowups"]) == int(done.sum()), causes
    assert causes["nonfinite"] == causes["object_speed"] == causes["object_spin"] == 0, causes


def test_each_throw_mode_advances_its_own_curriculum(catch_env, monkeypatch):
    """Underhand episodes all caught, overhand all missed: with per-mode curricula the underhand throws widen and
    the overhand ones stay at the easiest stage; with one shared curriculum both move together on the mixed rate."""
    env = catch_env
    saved = env.state_dict()
    for field, value in (("curriculum_min_episodes", 8), ("curriculum_ema", 0.5), ("throw_success_threshold", 0.4)):
        monkeypatch.setattr(env.cfg, field, value)
    N = env.num_envs
    mode = (torch.arange(N) % 2).float()  # odd worlds overhand
    ended, obj = torch.ones(N, dtype=torch.bool), torch.zeros(N, dtype=torch.long)
    try:
        for per_mode in (True, False):
            monkeypatch.setattr(env.cfg, "curriculum_per_mode", per_mode)
            env.load_state_dict({**saved, "throw_stage": 0.0, "success_ema": 0.0, "stage_episodes": 0})
            for _ in range(12):
                env._update_curriculum(ended, mode == 0, obj, mode)
                env._fold_curriculum()
            under, over = env.mode_throw_stage
            if per_mode:
                assert under > 0.5 and over == 0.0, env.mode_throw_stage
                assert env.curriculum()["throw_stage/underhand"] == under and env.throw_stage == 0.0
                # a checkpoint keeps both stages
                env.load_state_dict(env.state_dict())
                assert env.mode_throw_stage == [under, over]
                # and the next throws follow them: the easiest stage's speed cap (0.5 + 8.5 * 0.3 m/s) binds only
                # the overhand worlds
                env.mode_throw_stage = [1.0, 0.0]
                speeds, modes = [], []
                for _ in range(6):
                    env._begin_wait(torch.ones(N, dtype=torch.bool))
                    speeds.append(env.toss_vel.norm(dim=-1))
                    modes.append(env.mode.clone())
                speeds, modes = torch.cat(speeds), torch.cat(modes)
                assert speeds[modes > 0.5].max() <= 0.5 + 8.5 * 0.3 + 1e-4
                assert speeds[modes < 0.5].max() > 0.5 + 8.5 * 0.3
            else:
                assert under == over > 0.0, env.mode_throw_stage  # the mixed rate, 0.5, passed the 0.4 gate
    finally:
        env.load_state_dict(saved)
        env._begin_wait(torch.ones(N, dtype=torch.bool))
        env._refresh(force=True)


def test_the_episodes_reset_begins_are_left_out_of_the_curricula(catch_env):
    """reset() starts every world's episode at once, so its short failures end first: the curricula count only the
    episodes that begin after it (otherwise the success EMAs dip after every start and resume)."""
    env = catch_env
    saved = env.state_dict()
    still = torch.zeros(env.num_envs, env.num_actions)
    try:
        env.reset()
        env._fold_curriculum()  # episodes that ended before the reset are counted, as they should be
        before = env.total_episodes
        ended = torch.zeros(env.num_envs, dtype=torch.long)
        for _ in range(4 * env.max_episode_steps):
            ended += env.step(still)[2].long()
            if (ended >= 1).any() and (ended <= 1).all():
                env._fold_curriculum()  # some first episodes have ended, no second one yet: nothing counted
                assert env.total_episodes == before, ended
            if (ended >= 2).any():
                break
        env._fold_curriculum()
        assert (ended >= 2).any() and env.total_episodes > before  # a second episode is counted
    finally:
        env.load_state_dict(saved)
        env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))
        env._refresh(force=True)


def test_a_staggered_reset_spreads_the_first_throws_over_one_episode(catch_env):
    """reset(stagger=True), what training starts and resumes with: each world's first throw is held back a random
    number of refreshes, up to one episode, so episodes end at every phase from the first rollouts on (all thrown
    together, the first updates finish only failures, then a burst of catches). Until its throw a world waits
    parked: its episode cannot end and earns nothing. reset() alone still throws every world at once."""
    env = catch_env
    saved = env.state_dict()
    still = torch.zeros(env.num_envs, env.num_actions)
    obj = env.scene.body["object"]
    try:
        env.gen.manual_seed(3)
        env.reset(stagger=True)
        first_throw = torch.where(env.waiting, -1, 0)  # control step of each world's first throw
        assert (first_throw == 0).sum() < env.num_envs, "some worlds are held back"
        for step in range(1, env.max_episode_steps + env.cfg.refresh_every + 1):
            waited = env.waiting.clone()
            _, reward, done, info = env.step(still)
            first_throw = torch.where(waited & ~env.waiting & (first_throw < 0), step, first_throw)
            before = first_throw < 0  # not thrown yet
            assert not done[before].any() and (reward[before] == 0).all(), step
            assert (env.body_q[before, obj, 2] > 10.0).all(), "a world held back keeps its object parked"
            assert (before[info["held_back"]]).all(), "held back only until the refresh before its throw"
        assert (first_throw >= 0).all(), f"not every world thrown within one episode of the reset: {first_throw}"
        assert (first_throw <= env.max_episode_steps).all(), first_throw
        assert len(set(first_throw.tolist())) >= 3, f"the first throws are not spread: {first_throw.tolist()}"
        env.reset()
        assert not env.waiting.any(), "a plain reset throws every world at once"
    finally:
        env.load_state_dict(saved)
        env.reset()


def test_the_curricula_count_a_catch_only_with_its_episode(catch_env, replay, monkeypatch):
    """The episodes reset() begins are left out of the curricula, and their catches with them: counted without their
    episodes, the first generation's burst of catches after a resume drove the success EMA past 1 (1.44 on the GPU),
    where a throw or object stage could advance on it. Slow lobs into the palm and a hand that closes on them catch
    in the first generation; the curricula's running counts never hold more catches than episodes."""
    env = catch_env
    env.cfg.noise_start_pose = 0.0
    replay(palm_tosses(env))
    fold = env._fold_curriculum

    def checked_fold():  # the counts as each refresh folds them into the EMAs
        assert (env._cur_s <= env._cur_n).all(), (env._cur_s, env._cur_n)
        fold()

    monkeypatch.setattr(env, "_fold_curriculum", checked_fold)
    env.reset()
    first_generation_catches = 0
    for _ in range(env.max_episode_steps + 2 * env.cfg.refresh_every):
        action = closing_hand(env)
        first = env.first_generation.clone()
        _, _, done, info = env.step(action)
        first_generation_catches += int((done & info["success"] & first).sum())
        assert (env._cur_s <= env._cur_n).all(), (env._cur_s, env._cur_n)
    assert first_generation_catches > 0, "no catch in the first generation: the test saw nothing to leave out"


def test_the_overhand_track_can_have_its_own_gate(catch_env, monkeypatch):
    """CatchEnvCfg.overhand_success_threshold replaces the object and throw gates of the overhand track only."""
    env = catch_env
    all_objects = len(env.objects)
    for name, value in (("mode_throw_stage", [0.0, 0.0]), ("mode_success_ema", [0.0, 0.0]),
                        ("mode_stage_episodes", [1000, 1000]), ("mode_objects_unlocked", [all_objects, all_objects - 1])):
        monkeypatch.setattr(env, name, value)
    monkeypatch.setattr(env.cfg, "curriculum_ema", 1.0)  # the EMA is the last rate
    monkeypatch.setattr(env.cfg, "throw_success_threshold", 0.5)
    monkeypatch.setattr(env.cfg, "object_success_threshold", 0.6)
    monkeypatch.setattr(env.cfg, "overhand_success_threshold", None)
    assert env._advance(1, 64, 0.3)[:2] == (0.0, all_objects - 1)  # the shared gates: nothing opens at 0.3
    monkeypatch.setattr(env.cfg, "overhand_success_threshold", 0.25)
    assert env._advance(1, 64, 0.3)[:2] == (0.0, all_objects)  # overhand: its next object unlocks at 0.3 > 0.25
    env.mode_objects_unlocked = [all_objects, all_objects]
    assert env._advance(1, 64, 0.3)[0] == pytest.approx(0.1)  # and then its throws widen
    assert env._advance(0, 64, 0.3)[0] == 0.0  # underhand keeps the 0.5 throw gate


def test_cycled_objects_are_thrown_in_turn_over_all_worlds(catch_env, monkeypatch):
    """CatchEnvCfg.object_order = "cycle" (the evaluation protocol's): the n-th toss begun, whichever world begins
    it, throws object n mod the unlocked count, so every object is thrown equally often; "random" draws them."""
    env = catch_env
    N, num_objects = env.num_envs, len(env.objects)
    monkeypatch.setattr(env, "mode_objects_unlocked", [num_objects, num_objects])
    gen = torch.Generator().manual_seed(0)
    try:
        for order in ("cycle", "random"):
            monkeypatch.setattr(env.cfg, "object_order", order)
            begun = []
            for _ in range(12):  # a few worlds at a time, as episodes end
                worlds = torch.rand(N, generator=gen) < 0.4
                env._begin_wait(worlds)
                begun.append(env.variant_request[worlds].long() // env.num_scales)
            begun = torch.cat(begun)
            in_turn = (begun == (begun[0] + torch.arange(len(begun))) % num_objects).all()
            assert len(begun) > 20 and bool(in_turn) == (order == "cycle"), (order, begun.tolist())
    finally:
        env._begin_wait(torch.ones(N, dtype=torch.bool))
        env._refresh(force=True)


@pytest.mark.parametrize("field,value", [("speed", (9.0, 0.5)), ("physics_dt", 0.0), ("overhand_share", 1.5),
                                         ("overhand_pose", "palm_up"), ("arm_action", "ee"), ("split", "test"),
                                         ("obs_latency_steps", (-1, 3)), ("substeps", 0),
                                         ("approach_radius", 0.0), ("palm_faces_approach_scale", math.nan),
                                         ("overhand_success_threshold", 1.5), ("object_order", "sorted")])
def test_bad_cfg_raises_one_clear_error(field, value):
    from env import CatchEnv, CatchEnvCfg

    cfg = dataclasses.replace(CatchEnvCfg(), **{field: value})
    with pytest.raises(ValueError, match=field):
        CatchEnv(2, "cpu", cfg)


def test_benchmark_tosses_are_committed_and_replayable():
    from env import BENCHMARK_TOSSES, CatchEnvCfg, load_tosses

    with open(BENCHMARK_TOSSES) as f:
        tosses = json.load(f)["tosses"]
    assert len(tosses) == 25
    objects, _ = scene.load_objects(split="train")
    tl = load_tosses(BENCHMARK_TOSSES, [o["name"] for o in objects], CatchEnvCfg().object_scales)
    speed = tl["velocity"].norm(dim=-1)
    assert ((speed >= 0.5) & (speed <= 9.0)).all()
    horiz = tl["start"][:, :2].norm(dim=-1)
    assert ((horiz >= 0.5 - 1e-3) & (horiz <= 2.75 + 1e-3)).all()
    # every toss reaches its target under gravity
    t = (tl["target"] - tl["start"])[:, :2].norm(dim=-1) / tl["velocity"][:, :2].norm(dim=-1)
    reach = tl["start"] + tl["velocity"] * t.unsqueeze(-1) + 0.5 * torch.tensor([0, 0, -9.81]) * t.unsqueeze(-1) ** 2
    assert (reach - tl["target"]).norm(dim=-1).max() < 1e-3
    # and stays inside the arena on the way: a lob whose apex leaves max_range ends as "far" before it arrives
    cfg = CatchEnvCfg()
    apex = tl["start"][:, 2] + tl["velocity"][:, 2].clamp_min(0) ** 2 / (2 * 9.81)
    assert apex.max() <= cfg.max_apex + 1e-3
    assert apex.max() < cfg.max_range
    # and is what the current sampler draws (a stale file would be replayed with outdated throws)
    with tempfile.TemporaryDirectory() as tmp:
        from env import make_benchmark_tosses
        redrawn = os.path.join(tmp, "tosses.json")
        make_benchmark_tosses(redrawn)
        with open(redrawn) as f:
            assert json.load(f)["tosses"] == tosses, "assets/benchmark_tosses.json is stale: python env.py --make-benchmark-tosses"


def test_captured_refresh_matches_the_eager_one():
    """cfg.capture_refresh replays the solver notification from a graph: the same worlds, the same solver constants."""
    from env import CatchEnv, CatchEnvCfg

    envs = [CatchEnv(4, "cpu", CatchEnvCfg(seed=3, refresh_every=2, capture_refresh=c)) for c in (False, True)]
    for e in envs:
        e.reset()
    gen = torch.Generator().manual_seed(0)
    ended = 0
    for _ in range(60):
        a = torch.rand(4, envs[0].num_actions, generator=gen) * 2 - 1
        (_, r0, d0, _), (_, r1, d1, _) = (e.step(a) for e in envs)
        assert torch.equal(d0, d1)
        assert torch.allclose(r0, r1, atol=1e-5)
        ended += int(d0.sum())
    assert ended >= 2, "no episode ended: the test saw no refresh after the first"
    assert envs[1]._notify_graph is not None
    assert torch.allclose(envs[0].q, envs[1].q, atol=1e-5) and torch.allclose(envs[0].qd, envs[1].qd, atol=1e-4)
    m0, m1 = envs[0].physics.solver.mjw_model, envs[1].physics.solver.mjw_model
    for name in ("body_mass", "body_inertia", "body_invweight0", "dof_invweight0", "actuator_gainprm", "geom_friction"):
        a0, a1 = getattr(m0, name).numpy(), getattr(m1, name).numpy()
        assert np.allclose(a0, a1, rtol=1e-5, atol=1e-6), name
