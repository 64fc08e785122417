"""The depth camera behind the robot (Newton's batched ray tracer): known distances, far value, latency."""

import math

import numpy as np
import pytest
import torch

import scene
from test_env import write_user_manifest


@pytest.fixture(scope="module")
def depth_env(tmp_path_factory):
    from env import CatchEnv, CatchEnvCfg

    manifest = write_user_manifest(tmp_path_factory.mktemp("depth_objects"))
    cfg = CatchEnvCfg(manifest=manifest, object_scales=(1.0,), depth=True, depth_noise=0.0, depth_dropout=0.0,
                      obs_latency_steps=(2, 2), proprio_object="detect_vel", seed=3)
    env = CatchEnv(2, "cpu", cfg)
    env.reset()
    return env


def place_object(env, world, pos):
    import newton

    env.q[world, 22:25] = torch.as_tensor(pos, dtype=torch.float32)
    env.q[world, 25:29] = torch.tensor([0.0, 0.0, 0.0, 1.0])
    env.qd[world, 22:28] = 0.0
    newton.eval_fk(env.scene.model, env.physics.state_0.joint_q, env.physics.state_0.joint_qd, env.physics.state_0)


def test_depth_of_a_ball_at_a_known_distance(depth_env):
    env = depth_env
    cam = np.array(scene.CAMERA_POS)
    axis = np.array(env.cfg.depth_camera_target) - cam
    axis /= np.linalg.norm(axis)
    distance, radius = 0.5, 0.0325  # the user manifest's ball (variant 0)
    sel_ball = env.variant_object[env.variant[0]] == 0
    place_object(env, 0, cam + distance * axis)
    depth = env.render_depth()[0]
    H, W = depth.shape
    centre = depth[H // 2 - 1: H // 2 + 1, W // 2 - 1: W // 2 + 1]
    expected = distance - (radius if sel_ball else 0.0)
    if sel_ball:
        assert torch.allclose(centre, torch.full_like(centre, expected), atol=0.01), (centre, expected)
    else:  # the box's near face is at distance - (its half-extent along the axis): still well short of the floor
        assert (centre < distance).all() and (centre > distance - 0.06).all(), centre
    # above the horizon the rays hit nothing: the far value
    assert torch.allclose(depth[0], torch.full_like(depth[0], env.cfg.depth_far))
    # the same world with the object moved away: the centre sees past it, to the robot behind
    place_object(env, 0, (0.0, 0.0, 50.0))
    assert env.render_depth()[0][H // 2, W // 2] > distance + 0.03


def test_the_camera_sees_a_high_lob_near_its_apex(depth_env):
    # a full-range lob climbs well above the robot: at (0.3, 0, 1.6) m, 38 deg above the camera's level axis (and 62
    # deg above the first, downward aim, outside its 50 deg half field of view), the student must still see the ball
    env = depth_env
    cam = np.array(scene.CAMERA_POS)
    axis = np.array(env.cfg.depth_camera_target) - cam
    axis /= np.linalg.norm(axis)
    ball = np.array((0.3, 0.0, 1.6))
    place_object(env, 1, (0.0, 0.0, 50.0))
    without = env.render_depth()[1].clone()
    place_object(env, 1, ball)
    with_ball = env.render_depth()[1]
    pixels = (with_ball - without).abs() > 0.02
    assert pixels.any(), "the ball near the apex of a high lob is outside the depth image"
    planar = float((ball - cam) @ axis)  # the depth of its centre along the optical axis
    nearest = with_ball[pixels].min().item()
    assert planar - 0.08 < nearest < planar + 0.01, (nearest, planar)  # its near surface (ball or box variant)
    rows = torch.nonzero(pixels)[:, 0]
    assert (rows < pixels.shape[0] // 4).all(), rows  # near the top of the image (row 0 is up), a few pixels


def test_depth_observation_is_delayed_like_the_others(depth_env):
    env = depth_env
    frames = []
    for _ in range(5):
        obs, *_ = env.step(torch.zeros(env.num_envs, env.num_actions))
        frames.append(env.render_depth().clone())
        assert obs["depth"].shape == (env.num_envs, 1, env.cfg.depth_height, env.cfg.depth_width)
        if len(frames) > 2:
            # what the student sees now is what the camera saw two steps ago (float16 storage: ~1 mm)
            assert torch.allclose(obs["depth"][:, 0], frames[-3], atol=3e-3)


@pytest.mark.parametrize("pos", [(0.9, 0.25, 0.7), (1.6, -0.4, 1.1), (0.55, 0.35, 0.85)])
def test_the_detected_object_is_where_the_object_is(depth_env, pos):
    # where the depth frame puts the object (proprio_object "detect"): the centroid of its pixels, back-projected, lies
    # on the camera's side of its centre by less than its size, sideways and up as much as the object itself
    env = depth_env
    place_object(env, 0, pos)
    depth = env.render_depth()
    detected = env.detect_object(depth, torch.zeros_like(depth, dtype=torch.bool))[0]
    assert detected[3] == 1.0, "the object in plain view was not detected"
    centre, cam = torch.tensor(pos), torch.tensor(scene.CAMERA_POS, dtype=torch.float32)
    error = detected[:3] - centre
    assert error.norm() < 0.05, (detected, pos)  # the ball's radius is 3.25 cm, the box's half-diagonal 6.1 cm
    assert error @ (centre - cam) < 0, "the visible surface is on the camera's side of the centre"


def test_an_object_out_of_view_or_in_a_hole_is_not_detected(depth_env):
    env = depth_env
    place_object(env, 0, (0.0, 0.0, 50.0))  # parked far above: no pixel sees it
    depth = env.render_depth()
    holes = torch.zeros_like(depth, dtype=torch.bool)
    assert env.detect_object(depth, holes)[0].tolist() == [0.0, 0.0, 0.0, 0.0]
    place_object(env, 0, (0.9, 0.25, 0.7))
    depth = env.render_depth()
    assert env.detect_object(depth, holes)[0, 3] == 1.0
    # every pixel a dropout hole: the sensor returned nothing, so nothing is detected
    assert env.detect_object(depth, torch.ones_like(holes))[0].tolist() == [0.0, 0.0, 0.0, 0.0]
    place_object(env, 0, (3.6, 0.0, 0.6))  # past depth_far (3 m): out of the sensor's range
    depth = env.render_depth()
    assert env.detect_object(depth, holes)[0, 3] == 0.0


def test_the_detection_reaches_the_student_as_late_as_its_frame(depth_env):
    env = depth_env
    assert env.obs_dims["proprio"] == env.obs_fields["mode"][1] + 8  # "detect_vel": the detection, then the fit
    detections = []
    for _ in range(5):
        obs, *_ = env.step(torch.zeros(env.num_envs, env.num_actions))
        depth = env.render_depth()
        detections.append(env.detect_object(depth, torch.zeros_like(depth, dtype=torch.bool)))
        assert obs["proprio"].shape == (env.num_envs, env.obs_dims["proprio"])
        if len(detections) > 2:  # the latency is 2 steps, as for the frame
            assert torch.allclose(obs["proprio"][:, -8:-4], detections[-3], atol=1e-5)
            assert torch.equal(obs["proprio"][:, :-8], obs["policy"][:, :env.obs_fields["mode"][1]])


def test_the_velocity_fitted_to_the_detections_is_the_thrown_objects(depth_env):
    # proprio_object "detect_vel": in free flight, with every frame of the fit seeing the object, the velocity
    # fitted through the last detections is the object's own at the frame's time; before the throw it is unknown
    env = depth_env
    env.reset()
    frames, latency, dt = env.cfg.detect_vel_frames, 2, env.control_dt
    true_vel, thrown, fit = [], [], []
    for _ in range(90):
        obs, *_ = env.step(torch.zeros(env.num_envs, env.num_actions))
        true_vel.append(env.obs_field(obs["critic"], "obj_vel"))
        thrown.append(env.obs_field(obs["critic"], "thrown")[:, 0] > 0.5)
        fit.append(obs["proprio"][:, -4:])
    true_vel, thrown, fit = torch.stack(true_vel), torch.stack(thrown), torch.stack(fit)
    gravity = env.gravity.unsqueeze(0)  # (1, N, 3): this env's own draw, per world
    free = (true_vel[1:] - true_vel[:-1] - gravity * dt).norm(dim=-1) < 0.05  # no contact between steps s-1 and s
    compared, errors = 0, []
    for s in range(frames + latency + 1, len(fit)):
        frame = s - latency  # the step whose render the observation at s carries
        span = slice(frame - frames + 1, frame + 1)
        for w in range(env.num_envs):
            if not thrown[frame, w]:
                assert fit[s, w].tolist() == [0.0, 0.0, 0.0, 0.0], "a velocity before the throw"
            elif thrown[span, w].all() and free[frame - frames: frame, w].all() and fit[s, w, 3] == 1.0:
                compared += 1
                error, speed = float((fit[s, w, :3] - true_vel[frame, w]).norm()), float(true_vel[frame, w].norm())
                errors.append(round(error, 3))
                # m/s: noise-free depth, the visible surface shifts as the view does; a zero velocity fails
                assert error < min(0.5, 0.5 * speed), (error, speed)
    assert compared >= 5, f"only {compared} free-flight steps seen by all {frames} frames"
    assert float(np.median(errors)) < 0.15, errors  # measured 0.08-0.09 m/s; without the gravity term ~0.7
    print("fitted velocity errors (m/s):", errors)


def test_a_world_sees_only_its_own_object(depth_env):
    # the worlds share one space: each camera must render its own world alone, or a student at thousands of worlds
    # would see (and detect) the other worlds' objects
    env = depth_env
    place_object(env, 0, (0.0, 0.0, 50.0))
    place_object(env, 1, (0.0, 0.0, 50.0))
    empty = env.render_depth().clone()
    place_object(env, 0, (0.9, 0.25, 0.7))
    depth = env.render_depth()
    holes = torch.zeros_like(depth, dtype=torch.bool)
    detected = env.detect_object(depth, holes)
    assert (depth[0] - empty[0]).abs().max() > 0.1, "world 0 does not see its own object"
    assert torch.equal(depth[1], empty[1]), "world 1 sees world 0's object"
    assert detected[0, 3] == 1.0 and detected[1].tolist() == [0.0, 0.0, 0.0, 0.0]


def test_the_first_throw_after_a_reset_is_seen_as_late_as_any_other(depth_env):
    # after reset() the latency buffers hold the wait before the throw, as after every episode: the object appears
    # (thrown, detected) `latency` steps after its launch, not as a still object at its start for those steps
    env = depth_env
    obs = env.reset()
    assert not env.waiting.any(), "reset launches every world's first throw"
    seen = [obs]
    for _ in range(3):
        obs, *_ = env.step(torch.zeros(env.num_envs, env.num_actions))
        seen.append(obs)
    for k, o in enumerate(seen):  # the launch frame is step 0's; latency 2
        thrown = env.obs_field(o["policy"], "thrown")[:, 0]
        assert torch.equal(thrown, torch.full_like(thrown, float(k >= 2))), (k, thrown)
        if k < 2:  # parked far above before its launch: not in view, so not detected (the teacher is shown the
            # planned start with the thrown flag off, as in every wait)
            assert (o["proprio"][:, -8:] == 0).all(), o["proprio"][:, -8:]
    assert (seen[2]["proprio"][:, -5] == 1.0).all(), "the launch frame's object was not detected"


def test_a_supersampled_detection_sees_more_of_the_object_and_leaves_the_image_as_it_was(depth_env, tmp_path):
    """CatchEnvCfg.detect_supersample 3: the detection's render is 192x192, the student's image still 64x64 and the
    same picture (the centre pixel of each 3x3 block: the 64x64 render's own ray)."""
    import dataclasses

    from env import CatchEnv
    env1 = depth_env
    env2 = CatchEnv(2, "cpu", dataclasses.replace(env1.cfg, detect_supersample=3))
    env2.reset()
    obs, *_ = env2.step(torch.zeros(env2.num_envs, env2.num_actions))
    assert obs["depth"].shape == (2, 1, env1.cfg.depth_height, env1.cfg.depth_width)
    assert env2.obs_dims["depth"] == env1.obs_dims["depth"]
    far_pos = (2.0, 0.2, 0.9)  # 2.6 m from the camera (inside depth_far, 3 m): the ball is 0.9 px of the 64x64 frame
    images, detections, pixels = [], [], []
    env2.q[:, :22] = env1.q[:, :22]  # the robot as the module's env has it (earlier tests stepped it)
    for env in (env1, env2):
        place_object(env, 0, far_pos)
        place_object(env, 1, far_pos)
        depth = env.render_depth()
        holes = torch.zeros_like(depth, dtype=torch.bool)
        detections.append(env.detect_object(depth, holes)[0])
        k = env.cfg.detect_supersample
        images.append(depth[0, k // 2::k, k // 2::k])
        hit = env.shape_index_view.to(torch.int64).clamp(max=env.shape_is_object.numel() - 1)
        pixels.append(int((env.shape_is_object[hit] & (env.depth_view < env.cfg.depth_far))[0].sum()))
    assert images[0].shape == images[1].shape
    # the same rays (a quarter-pixel shift, k = 2, moves 24% of them by over 1 cm: the far floor's rows)
    assert torch.allclose(images[0], images[1], atol=1e-3), (images[0] - images[1]).abs().max()
    # nine times the rays: the 3.25 cm ball 2.6 m out, which one ray of the 64x64 frame hits or none, is found
    assert pixels[1] >= 3 and pixels[1] >= 6 * pixels[0], pixels
    with pytest.raises(ValueError, match="odd"):
        dataclasses.replace(env1.cfg, detect_supersample=2).validate()
    for detected, seen in zip(detections, pixels):
        assert detected[3] == float(seen > 0), (detected, seen)
        if seen:
            assert (detected[:3] - torch.tensor(far_pos)).norm() < 0.08, detected
