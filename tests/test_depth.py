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
                      obs_latency_steps=(2, 2), seed=3)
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
