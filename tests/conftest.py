"""Shared test set-up: Warp on the CPU without gradients, one small robot scene per session.

Warp compiles every kernel module on first use (tens of seconds each on 2 cores), so the tests
share one physics scene (`robot_physics`) instead of building their own.
"""

import os
import sys

import numpy as np
import pytest
import warp as wp

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
wp.config.enable_backward = False
wp.config.quiet = True

BALL_RADIUS = 0.035  # m
BOX_HALF = (0.03, 0.04, 0.05)  # m


def primitive_objects():
    """Two objects with exactly known geometry: a 100 g ball and a 200 g box."""
    ball_i = 0.4 * 0.1 * BALL_RADIUS**2
    hx, hy, hz = BOX_HALF
    box_i = np.diag([0.2 * (hy**2 + hz**2) / 3, 0.2 * (hx**2 + hz**2) / 3, 0.2 * (hx**2 + hy**2) / 3])
    return [
        {"name": "ball", "mass": 0.1, "com": [0, 0, 0], "inertia": (np.eye(3) * ball_i).tolist(),
         "collision": [{"type": "sphere", "radius": BALL_RADIUS}]},
        {"name": "box", "mass": 0.2, "com": [0, 0, 0], "inertia": box_i.tolist(),
         "collision": [{"type": "box", "half_extents": list(BOX_HALF)}]},
    ]


@pytest.fixture(scope="session")
def robot_physics():
    """Two worlds of robot + a switchable ball/box object, stepped eagerly on the CPU."""
    import scene

    sc = scene.build_scene(2, primitive_objects(), (1.0,), device="cpu")
    return scene.Physics(sc, graph=True)


@pytest.fixture(scope="session")
def robot_physics_collide2():
    """The same two worlds with collision detection every second substep (CatchEnvCfg.collide_every = 2), at the 2.5 ms
    step it needs (at the default 3.33 ms a 9 m/s throw would outrun the 5 cm speculative gap between passes)."""
    import scene

    sc = scene.build_scene(2, primitive_objects(), (1.0,), device="cpu")
    return scene.Physics(sc, graph=True, collide_every=2, dt=0.0025, substeps=8)
