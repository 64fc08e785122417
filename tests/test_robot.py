"""The robot and scene models: kinematics against UFactory's DH table, published limits, joint order,
PD control of hand and arm, contacts that hold a ball, and per-world object variants."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import warp as wp

import newton
import scene
from conftest import BALL_RADIUS, BOX_HALF

# UFactory's standard DH table for the xArm6 (theta offset rad, d m, alpha rad, a m), written here
# independently of the URDF so that the two can be compared.
XARM6_DH = [
    (0.0, 0.267, -math.pi / 2, 0.0),
    (-1.3849179, 0.0, 0.0, 0.28948866),
    (1.3849179, 0.0, -math.pi / 2, 0.0775),
    (0.0, 0.3425, math.pi / 2, 0.0),
    (0.0, 0.0, -math.pi / 2, 0.076),
    (0.0, 0.097, 0.0, 0.0),
]
PUBLISHED_LIMITS = [(-2 * math.pi, 2 * math.pi), (-2.059, 2.0944), (-3.927, 0.19198), (-2 * math.pi, 2 * math.pi),
                    (-1.69297, math.pi), (-2 * math.pi, 2 * math.pi)]
PUBLISHED_EFFORT = [50, 50, 32, 32, 32, 20]
FINGER_LIMITS = {"mcp_side": (-1.047, 1.047), "mcp_fwd": (-0.314, 2.23), "pip": (-0.506, 1.885), "dip": (-0.366, 2.042)}
THUMB_LIMITS = [(-0.349, 2.094), (-0.47, 2.443), (-1.20, 1.90), (-1.34, 1.88)]  # LEAP_Hand_Sim set


def dh_fk(q):
    T = np.eye(4)
    for qi, (off, d, alpha, a) in zip(q, XARM6_DH):
        th = qi + off
        ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(alpha), math.sin(alpha)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]])
    return T


def body_transform(body_q_row):
    return wp.transform(wp.vec3(*body_q_row[:3]), wp.quat(*body_q_row[3:]))


def world_point(physics, world, body_name, offset):
    sc = physics.scene
    row = physics.state_0.body_q.numpy()[world * sc.bodies_per_world + sc.body[body_name]]
    return np.array(wp.transform_point(body_transform(row), wp.vec3(*offset)))


def palm_frame(physics, world):
    sc = physics.scene
    row = physics.state_0.body_q.numpy()[world * sc.bodies_per_world + sc.body["palm"]]
    tf = body_transform(row)
    centre = np.array(wp.transform_point(tf, wp.vec3(*sc.frames["palm_center"][1])))
    normal = np.array(wp.transform_vector(tf, wp.vec3(0.0, 0.0, 1.0)))
    return centre, normal


def fingertip_palm_distances(physics, world):
    centre, _ = palm_frame(physics, world)
    frames = physics.scene.frames
    return np.array([np.linalg.norm(world_point(physics, world, f"{f}_tip", frames[f"{f}_fingertip"][1]) - centre)
                     for f in scene.FINGERS])


def set_world(physics, world, arm_q, hand_q=None, obj_pos=(1.0, 1.0, 0.5), obj_vel=(0, 0, 0), variant=None):
    """Put one world in a given configuration at rest (targets = configuration)."""
    sc, model = physics.scene, physics.model
    if variant is not None:
        sel = np.full(sc.num_worlds, -1, np.int32)
        sel[world] = variant
        bodies = np.arange(sc.num_worlds, dtype=np.int32) * sc.bodies_per_world + sc.body["object"]
        flags = model.select_body_variants(wp.array(sel, dtype=wp.int32), bodies=wp.array(bodies, dtype=wp.int32))
        physics.solver.notify_model_changed(flags)
    nq, nd = sc.coords_per_world, sc.dofs_per_world
    q = physics.state_0.joint_q.numpy()
    qd = physics.state_0.joint_qd.numpy()
    q[world * nq: world * nq + 6] = arm_q
    q[world * nq + 6: world * nq + 22] = scene.HAND_OPEN if hand_q is None else hand_q
    q[world * nq + 22: world * nq + 25] = obj_pos
    q[world * nq + 25: world * nq + 29] = (0, 0, 0, 1)
    qd[world * nd: (world + 1) * nd] = 0.0
    qd[world * nd + 22: world * nd + 25] = obj_vel
    physics.state_0.joint_q.assign(q)
    physics.state_0.joint_qd.assign(qd)
    target = physics.control.joint_target_q.numpy()
    target[world * nq: world * nq + 22] = q[world * nq: world * nq + 22]
    physics.control.joint_target_q.assign(target)
    mask = np.zeros(sc.num_worlds + 1, bool)
    mask[world] = True
    physics.solver.reset(physics.state_0, world_mask=wp.array(mask, dtype=bool), flags=0)
    newton.eval_fk(model, physics.state_0.joint_q, physics.state_0.joint_qd, physics.state_0)


def set_targets(physics, world, arm_q=None, hand_q=None):
    nq = physics.scene.coords_per_world
    target = physics.control.joint_target_q.numpy()
    if arm_q is not None:
        target[world * nq: world * nq + 6] = arm_q
    if hand_q is not None:
        target[world * nq + 6: world * nq + 22] = hand_q
    physics.control.joint_target_q.assign(target)


def run(physics, seconds):
    for _ in range(int(round(seconds / (physics.dt * physics.substeps)))):
        physics.step()


# Level palm-up pose (grid search over the DH model): palm centre ~(0.30, 0, 0.36) m, normal +z.
ARM_PALM_UP = (0.0, 0.24, -0.32, math.pi, 3.04, 0.0)
CUPPED = [0.35, 0.0, 0.3, 0.2] * 3 + [0.6, 0.5, 0.3, 0.2]
CLOSED = [1.4, 0.0, 1.2, 1.0] * 3 + [1.5, 1.2, 1.0, 0.8]


def test_fk_matches_dh_table(robot_physics):
    rng = np.random.default_rng(0)
    sc, model = robot_physics.scene, robot_physics.model
    state = model.state()
    lower, upper = model.joint_limit_lower.numpy()[:6], model.joint_limit_upper.numpy()[:6]
    for _ in range(25):
        q_arm = rng.uniform(np.maximum(lower, -math.pi), np.minimum(upper, math.pi))
        q = model.joint_q.numpy().copy()
        q[:6] = q_arm
        newton.eval_fk(model, wp.array(q, dtype=float), model.joint_qd, state)
        row = state.body_q.numpy()[sc.body["link6"]]
        tf = body_transform(row)
        expected = dh_fk(q_arm)
        pos_err = np.linalg.norm(np.array(wp.transform_get_translation(tf)) - expected[:3, 3])
        rot = np.array(wp.quat_to_matrix(wp.transform_get_rotation(tf))).reshape(3, 3)
        angle = math.degrees(math.acos(np.clip((np.trace(rot.T @ expected[:3, :3]) - 1) / 2, -1, 1)))
        assert pos_err < 1e-3, f"flange position off by {pos_err * 1000:.2f} mm at q={q_arm}"
        assert angle < 0.1, f"flange orientation off by {angle:.3f} deg at q={q_arm}"


def test_joint_order_limits_speeds_efforts(robot_physics):
    model, sc = robot_physics.model, robot_physics.scene
    labels = [label.split("/")[-1] for label in model.joint_label[: len(scene.ROBOT_JOINTS)]]
    assert labels == scene.ROBOT_JOINTS
    assert sc.dofs_per_world == scene.NUM_ROBOT_DOFS + 6  # + the object's free joint
    lower, upper = model.joint_limit_lower.numpy(), model.joint_limit_upper.numpy()
    vel, effort = model.joint_velocity_limit.numpy(), model.joint_effort_limit.numpy()
    for k in range(6):
        assert lower[k] == pytest.approx(PUBLISHED_LIMITS[k][0], abs=1e-4)
        assert upper[k] == pytest.approx(PUBLISHED_LIMITS[k][1], abs=1e-4)
        assert vel[k] == pytest.approx(math.pi, abs=1e-5)
        assert effort[k] == pytest.approx(PUBLISHED_EFFORT[k])
    for k, name in enumerate(scene.HAND_JOINTS):
        dof = 6 + k
        expected = THUMB_LIMITS[k - 12] if name.startswith("thumb") else FINGER_LIMITS[name.split("_", 1)[1]]
        assert (lower[dof], upper[dof]) == pytest.approx(expected, abs=1e-5), name
        assert vel[dof] == pytest.approx(8.48, abs=1e-5)
        assert effort[dof] == pytest.approx(0.93)
    assert [scene.HAND_JOINTS[i] for i in scene.LEAP_API_FROM_SIM[:4]] == ["index_mcp_side", "index_mcp_fwd", "index_pip", "index_dip"]


def test_urdf_masses_and_frames():
    xarm = ET.parse(scene.XARM_URDF).getroot()
    masses = {link.get("name"): float(link.find("inertial/mass").get("value")) for link in xarm.findall("link")}
    assert masses == pytest.approx({"link_base": 2.7, "link1": 2.16, "link2": 1.71, "link3": 1.384, "link4": 1.115,
                                    "link5": 1.275, "link6": 0.1096})
    leap = ET.parse(scene.LEAP_URDF).getroot()
    hand_mass = sum(float(m.get("value")) for m in leap.iter("mass"))
    assert hand_mass == pytest.approx(0.746, abs=0.002)
    frames = scene.urdf_frames(scene.LEAP_URDF)
    assert set(frames) == {"palm_center"} | {f"{f}_fingertip" for f in scene.FINGERS}
    assert len([j for j in leap.findall("joint") if j.get("type") == "revolute"]) == 16


def test_hand_opens_and_closes_under_position_control(robot_physics):
    set_world(robot_physics, 0, ARM_PALM_UP)
    run(robot_physics, 0.3)
    open_dist = fingertip_palm_distances(robot_physics, 0)
    set_targets(robot_physics, 0, hand_q=CLOSED)
    run(robot_physics, 0.6)
    closed_dist = fingertip_palm_distances(robot_physics, 0)
    assert np.all(closed_dist < open_dist - 0.03), (open_dist, closed_dist)
    q = robot_physics.state_0.joint_q.numpy()[6:22]
    assert np.abs(q - CLOSED).max() < 0.15, q
    set_targets(robot_physics, 0, hand_q=scene.HAND_OPEN)
    run(robot_physics, 0.6)
    reopened = fingertip_palm_distances(robot_physics, 0)
    assert np.allclose(reopened, open_dist, atol=0.01), (open_dist, reopened)


@pytest.mark.parametrize("pose", [scene.ARM_HOME_UNDERHAND, scene.ARM_HOME_OVERHAND, scene.ARM_HOME_PALM_DOWN,
                                  ARM_PALM_UP])
def test_arm_holds_pose_against_gravity(robot_physics, pose):
    set_world(robot_physics, 1, pose)
    run(robot_physics, 1.0)
    q = robot_physics.state_0.joint_q.numpy()[robot_physics.scene.coords_per_world:][:6]
    assert np.abs(q - np.array(pose)).max() < 0.01, q - np.array(pose)


@pytest.mark.parametrize("pose,centre,normal,fingers", [
    (scene.ARM_HOME_UNDERHAND, (0.31, 0.0, 0.35), (0.48, 0.0, 0.88), None),  # palm up, tilted 30 deg to the thrower
    (scene.ARM_HOME_OVERHAND, (0.30, 0.0, 0.42), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),  # facing the thrower, fingers up
    (scene.ARM_HOME_PALM_DOWN, (0.29, 0.0, 0.45), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0)),  # facing the floor, fingers out
])
def test_start_poses_put_the_palm_where_scene_py_says(robot_physics, pose, centre, normal, fingers):
    set_world(robot_physics, 1, pose)
    run(robot_physics, 0.1)
    got_centre, got_normal = palm_frame(robot_physics, 1)
    assert np.linalg.norm(got_centre - np.array(centre)) < 0.015, got_centre
    assert np.dot(got_normal, normal) > 0.98, got_normal
    if fingers is not None:  # palm centre -> mean fingertip of the open hand
        tips = np.mean([world_point(robot_physics, 1, f"{f}_tip", robot_physics.scene.frames[f"{f}_fingertip"][1])
                        for f in scene.FINGERS], axis=0)
        direction = (tips - got_centre) / np.linalg.norm(tips - got_centre)
        assert np.dot(direction, fingers) > 0.9, direction


def test_ball_dropped_on_palm_comes_to_rest_in_it(robot_physics):
    set_world(robot_physics, 0, ARM_PALM_UP, CUPPED, variant=0)
    run(robot_physics, 0.3)
    centre, normal = palm_frame(robot_physics, 0)
    assert normal[2] > 0.99
    set_world(robot_physics, 0, ARM_PALM_UP, CUPPED, obj_pos=centre + (0.0, 0.0, 0.15))
    run(robot_physics, 2.0)
    ball = world_point(robot_physics, 0, "object", (0, 0, 0))
    height = np.dot(ball - centre, normal)
    # within the palm's footprint (102 x 120 mm) or against the curled fingers at its edge
    assert np.linalg.norm((ball - centre) - height * normal) < 0.06, ball - centre
    assert BALL_RADIUS - 0.006 < height < BALL_RADIUS + 0.01, height  # resting on the palm, not in it
    speed = np.linalg.norm(robot_physics.state_0.body_qd.numpy()[robot_physics.scene.body["object"]][:3])
    assert speed < 0.05, speed
    # at rest, the contact sensor reads the ball's weight, all of it from the robot's shapes, none from the floor
    forces = robot_physics.sensor.force_matrix.numpy().reshape(robot_physics.scene.num_worlds, -1, 3)[0]
    assert np.allclose(forces[0], 0.0)
    np.testing.assert_allclose(forces[1:].sum(0) @ normal, 0.1 * 9.81, rtol=0.03)


@pytest.mark.parametrize("speed", [5.0, 9.0])  # 9 m/s: the fastest throw of the task
@pytest.mark.parametrize("physics", ["robot_physics", "robot_physics_collide2"])  # collision before every substep, every 2nd
def test_ball_thrown_at_the_palm_does_not_pass_through_it(physics, speed, request):
    robot_physics = request.getfixturevalue(physics)
    set_world(robot_physics, 0, ARM_PALM_UP, CUPPED, variant=0)
    run(robot_physics, 0.2)
    centre, normal = palm_frame(robot_physics, 0)
    set_world(robot_physics, 0, ARM_PALM_UP, CUPPED, obj_pos=centre + 0.16 * normal, obj_vel=-speed * normal)
    lowest = np.inf
    for _ in range(15):
        robot_physics.step()
        ball = world_point(robot_physics, 0, "object", (0, 0, 0))
        lowest = min(lowest, np.dot(ball - centre, normal))
    assert lowest > BALL_RADIUS - 0.015, f"ball centre reached {lowest * 1000:.1f} mm above the palm face"


def test_body_variants_switch_per_world(robot_physics):
    # world 0 gets the ball, world 1 the box; both dropped on the floor away from the robot
    set_world(robot_physics, 0, scene.ARM_HOME_UNDERHAND, obj_pos=(1.0, 0.8, 0.3), variant=0)
    set_world(robot_physics, 1, scene.ARM_HOME_UNDERHAND, obj_pos=(1.0, 0.8, 0.3), variant=1)
    run(robot_physics, 1.0)
    sc = robot_physics.scene
    z = robot_physics.state_0.body_q.numpy()[[sc.body["object"], sc.bodies_per_world + sc.body["object"]], 2]
    assert z[0] == pytest.approx(BALL_RADIUS, abs=0.004)
    assert z[1] == pytest.approx(BOX_HALF[2], abs=0.004)  # dropped upright, it stands on its 6 x 8 cm face
    mass = robot_physics.model.body_mass.numpy()[[sc.body["object"], sc.bodies_per_world + sc.body["object"]]]
    assert mass == pytest.approx([0.1, 0.2])
    # and switched the other way round mid-run
    set_world(robot_physics, 0, scene.ARM_HOME_UNDERHAND, obj_pos=(1.0, 0.8, 0.3), variant=1)
    set_world(robot_physics, 1, scene.ARM_HOME_UNDERHAND, obj_pos=(1.0, 0.8, 0.3), variant=0)
    run(robot_physics, 1.0)
    z = robot_physics.state_0.body_q.numpy()[[sc.body["object"], sc.bodies_per_world + sc.body["object"]], 2]
    assert z[0] == pytest.approx(BOX_HALF[2], abs=0.004)
    assert z[1] == pytest.approx(BALL_RADIUS, abs=0.004)
