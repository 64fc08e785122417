"""The batched catching environment: thousands of worlds, each throwing an object at the robot.

    python env.py --bench --worlds 1024 4096 8192     # env-steps/s with random actions (GPU)
    python env.py --bench --worlds 1024 4096 --depth 64 128   # ... and with the depth camera on (student phase)

`CatchEnv(num_envs, device, cfg=None)` (no cfg: the paper's set-up) simulates `num_envs` worlds of
xArm6 + LEAP hand + one thrown object (scene.py) on Newton's MuJoCo-Warp solver, and exposes
`reset() -> obs` and `step(actions) -> (obs, reward, done, info)`, all torch tensors on the env's
device, zero-copy views of the Warp state. Everything per world is a torch op over all worlds; the
physics of one control step is one CUDA graph.

An episode: a short wait (the world's object is parked far above the scene until the next object
refresh, see below), the throw (the object is launched on a ballistic path through a target in the
reach box), the catch, and a hold phase. It ends when the object touches the floor, leaves the
reach range, or at the time limit; it is a success when the object is held in the hand, off the
floor, through the final `hold_s` seconds (`success()` below says exactly what "held" means).

Object refresh: switching a world's object (Newton body variants) and re-randomising masses,
friction, gains and gravity needs a solver notification that costs ~32 ms for 8192 worlds on an
H100 whatever the number of worlds changed (docs/benchmarks.md). So worlds that reset wait, parked,
and every `refresh_every` control steps all waiting worlds get their new object and parameters in
one notification and are thrown together. The wait is part of the next episode, with zero reward.
`reset(stagger=True)` (what training uses) holds each world's first throw back a random number of refreshes,
spread over one episode, so that the first rollouts after a start or a resume hold every phase of an episode, as
later ones do, rather than every world's flight, then every world's catch, together.

Host syncs inside `step`: one per object refresh (reading which worlds wait, to skip an idle
refresh), none otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
import typing
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

wp.config.quiet = True

import mujoco_warp  # noqa: E402
import newton  # noqa: E402

import rewards  # noqa: E402
import scene  # noqa: E402

ROOT = os.path.dirname(os.path.abspath(__file__))
MODE_NAMES = ("underhand", "overhand")  # the throw mode: 0 and 1 in obs, info["mode"] and the toss files
# why a world was reset as blown up (info["blowup_causes"] counts worlds per entry): a non-finite state, an arm or a
# hand joint past CatchEnvCfg.blowup_speed, the object past blowup_object_speed or blowup_object_spin
BLOWUP_CAUSES = ("nonfinite", "arm_joint_speed", "hand_joint_speed", "object_speed", "object_spin")


# how many numbers each CatchEnvCfg.proprio_object appends to obs["proprio"]
PROPRIO_OBJECT_SIZE = {"none": 0, "detect": 4, "oracle": 4, "detect_vel": 8, "oracle_vel": 8}


@dataclass
class CatchEnvCfg:
    """Every field: unit, and the paper (source paper) or another source where there is one."""

    # --- objects
    manifest: str = "assets/objects/manifest.json"  # path (relative: to the working directory, else to the
    #                                                 repository); a user's manifest in the same format works the same
    split: str = "train"  # "train" (12 objects) or "novel" (18), paper: 12 training / 18 novel objects
    object_scales: tuple[float, ...] = (0.8, 0.9, 1.0, 1.15, 1.3, 1.5, 1.65)  # unitless bins; paper sees the hand's limit above 1.5x
    object_mass_range: tuple[float, ...] = (0.8, 1.2)  # x the manifest mass (scaled with size^3), domain randomisation
    object_mass_max: float = 0.6  # kg, the LEAP hand's payload range; heavier draws are clipped
    object_friction_range: tuple[float, ...] = (0.5, 1.2)  # Coulomb mu of the object, domain randomisation
    # which mu a contact of the object takes. "object": the object's own (its shapes get a higher MuJoCo geom
    # priority), so the randomisation above acts on the hand's grip. "max": MuJoCo's rule for equal priorities, the
    # larger of the two shapes', i.e. max(scene.ROBOT_MU = 1.0, object mu) against the hand: randomised only above 1.0,
    # what every run before the thirty-fifth session trained with (checkpoints that predate the field keep it)
    object_friction_rule: str = "object"
    # the object's contact softness (MuJoCo solref). "authored": scene.CONTACT_SOLREF (0.005 s, raised by MuJoCo to
    # 2 x the physics step), like every other shape. "variant_default": what runs before the thirty-fifth session had:
    # each object switched in at a refresh took MuJoCo's default 0.02 s, which a contact with the hand mixes half and
    # half with the hand's into 0.0125 s, 2.5 times as soft as meant
    object_solref: str = "authored"
    object_order: str = "random"  # "random": every toss draws its object from the unlocked set; "cycle": the n-th
    #   toss begun (over all worlds) throws object n mod unlocked, every object equally often (evaluate.py's protocol:
    #   the first 12 tosses are the 12 training objects, so 12 worlds throw every one at once)
    # --- throws (paper: 0.5-9 m/s from 0.5-2.75 m away and 0.25-2 m high into the reach box, 0-150 deg, 0-40 deg/s spin)
    target_x: tuple[float, ...] = (0.1, 0.45)  # m forward, robot base frame (paper)
    target_y: tuple[float, ...] = (-0.4, 0.4)  # m sideways (paper)
    target_z: tuple[float, ...] = (0.2, 0.55)  # m high (paper)
    start_distance: tuple[float, ...] = (0.5, 2.75)  # m, horizontal distance from the robot base (paper)
    start_height: tuple[float, ...] = (0.25, 2.0)  # m (paper)
    start_azimuth_deg: float = 45.0  # deg either side of straight ahead (+x); ours
    speed: tuple[float, ...] = (0.5, 9.0)  # m/s launch speed (paper)
    launch_angle_deg: tuple[float, ...] = (0.0, 150.0)  # deg, elevation of the launch velocity (paper)
    spin_deg_s: tuple[float, ...] = (0.0, 40.0)  # deg/s about a random axis (paper)
    max_apex: float = 2.5  # m, highest point of a throw (ours: keeps lobs indoors and inside max_range)
    toss_file: str | None = None  # JSON list of tosses to replay world by world (assets/benchmark_tosses.json)
    # 0: each episode's throw and randomised physics are drawn when its world frees up, from the env's one stream, so
    # two policies at one seed meet different throws. M > 0 (evaluation, curricula off): the first M throws launched,
    # over all worlds, are drawn up front from the seed, each with its episode's randomised parameters, and the n-th
    # launch takes row n (n mod M past the end): any policy at one seed meets the same n-th throw (evaluate.py
    # --paired-tosses). Observation noise and the physics itself still differ
    toss_table: int = 0
    overhand_share: float = 0.5  # share of overhand throws; the rest underhand (palm-up start)
    overhand_pose: str = "palm_forward"  # overhand start: "palm_forward" (palm toward the thrower, fingers up) or
    #   "palm_down" (issue 3's wording; 0.0% of overhand throws caught after 94 M steps, docs/overhand_diagnosis.py)
    # --- curricula
    throw_curriculum: bool = True
    throw_stage_start: float = 0.0  # 0 = easiest throws, 1 = the full ranges above
    throw_stage_step: float = 0.1  # stage increase when the success rate crosses the threshold
    throw_success_threshold: float = 0.6  # success rate (EMA over recent episodes) to advance
    object_curriculum: bool = True
    objects_start: int = 2  # ball and cuboid first (paper)
    object_success_threshold: float = 0.6  # success rate of the unlocked set to unlock the next object
    curriculum_ema: float = 0.02  # weight of one refresh's successes in the running success rate
    curriculum_min_episodes: int = 200  # episodes at a stage before it may advance
    curriculum_per_mode: bool = True  # underhand and overhand throws keep separate curricula (stage, objects, success
    #                                   rate): the first GPU run caught 60% of easy underhand throws and 0% of
    #                                   overhand ones, so a shared 0.6 gate never opened for either
    # the overhand track's object and throw gates, in place of the two above (None: the same gates). Under the 0.6
    # gates the update-720 teacher's overhand track still trained on 2 objects at stage 0 (success EMA 0.27) while the
    # protocol throws all 12 at the full ranges: 2.1% caught. 80 updates at 0.2 unlocked all 12 objects and reached
    # stage 0.4; overhand catches on the protocol 2.1% -> 11.5% (docs/benchmarks.md, tenth session)
    overhand_success_threshold: float | None = 0.2
    # --- timing (paper: ~190 ms latency)
    # s; a 9 m/s throw moves 30 mm a step, more than a phalanx (22 mm): collision before every step with speculative
    # contacts stops it all the same (tests/test_robot.py). 8 x 2.5 ms until the thirty-fourth session; 6 x 3.33 ms
    # runs 20% more env-steps/s with random actions on an H100 (docs/benchmarks.md, "Fewer substeps")
    physics_dt: float = 0.02 / 6
    substeps: int = 6  # physics steps per control step: 20 ms control period, 50 Hz policy
    episode_s: float = 2.6  # s from launch to the end: the longest flights (~1.3 s) plus the hold
    hold_s: float = 0.5  # s the object must stay in the hand at the end for a success
    refresh_every: int = 8  # control steps between object refreshes (see module docstring)
    capture_refresh: bool = True  # replay the refresh's solver notification from a graph captured at the first refresh
    #                               (Newton allows capturing it): 219,195 -> 259,314 env-steps/s at 8192 worlds, H200
    #                               (docs/benchmarks.md); eager: --no-capture-refresh (env.py --bench), --no-env.capture-refresh
    obs_latency_steps: tuple[int, ...] = (7, 10)  # control steps (20 ms each) the observations lag, inclusive
    action_latency_steps: tuple[int, ...] = (0, 1)  # control steps the actions lag: 140-220 ms in all, ~190 ms mean
    # --- noise (std devs of Gaussian observation noise)
    noise_obj_pos: float = 0.01  # m
    noise_obj_rot: float = 0.05  # rad
    noise_obj_vel: float = 0.1  # m/s
    noise_obj_angvel: float = 0.2  # rad/s
    noise_ee_pos: float = 0.005  # m
    noise_joint_pos: float = 0.01  # rad
    noise_joint_vel: float = 0.1  # rad/s
    noise_start_pose: float = 0.05  # rad on every robot joint at episode start
    # --- domain randomisation at refresh
    gravity_noise: float = 0.1  # m/s^2 per axis around (0, 0, -9.81)
    robot_mass_range: tuple[float, ...] = (0.9, 1.1)  # x every robot link mass
    pd_gain_range: tuple[float, ...] = (0.85, 1.15)  # x every PD gain
    # --- actions
    arm_action_scale: float = 1.0  # x the published joint speed (pi rad/s) per unit action: arm targets move by a * v_max * dt
    arm_action: str = "joint"  # "joint": the 6 arm actions are joint velocities (a * arm_action_scale * v_max);
    #   "palm": they are the palm centre's velocity (a[:3] * palm_speed) and angular velocity (a[3:6] * palm_rate) in
    #   the base frame, turned into joint velocities by damped least squares on Newton's articulation Jacobian
    palm_speed: float = 1.0  # m/s per unit action ("palm"); the xArm6's published top tool speed is 1 m/s
    palm_rate: float = math.pi  # rad/s per unit action ("palm")
    ik_damping: float = 0.02  # damped-least-squares lambda ("palm"), m: bounds joint speeds near singularities
    ik_rotation_weight: float = 0.1  # m per rad ("palm"): the palm-forward overhand pose is near-singular (smallest
    #   singular value of its Jacobian ~0.03), where an equal weight lets the turn rate starve the linear velocity
    hand_action: str = "absolute"  # "absolute": a in [-1, 1] maps onto the joint range (LEAP_Hand_Sim style)
    # --- success and episode end
    hold_radius: float = 0.12  # m, object centre within this of the palm centre counts as in the hand
    floor_contact_force: float = 0.05  # N from the floor on the object ends the episode
    max_range: float = 3.5  # m from the base: beyond, the object has left
    blowup_speed: float = 50.0  # rad/s on any robot joint (6x the fastest real joint): the world is reset and counted
    blowup_object_speed: float = 30.0  # m/s of the object (3x the fastest throw)
    blowup_object_spin: float = 500.0  # rad/s of the object: a small object struck by a finger can spin ~80 rad/s
    # --- rewards (paper Table I scales live in rewards.REWARD_SCALES)
    mu_force_closure: float = 0.8  # friction used by the force-closure test (= scene.OBJECT_MU)
    torsional_mu: float = 0.005  # m, soft-finger torsion of the LEAP pads
    fc_num_dirs: int = 256  # wrench-space directions of the force-closure sweep (rewards.force_closure)
    fc_refine_iters: int = 0  # 0: the plain support-function sweep (an upper bound of eps), cheap enough per step
    grasp_radius: float = 0.08  # m, object this close to the palm centre counts as in the grasp for fingertip_palm_norm
    open_dist: float = 0.15  # m, mean fingertip-palm distance of the open hand
    # not in Table I (rewards.EXTRA_TERMS; 0 leaves it out): the object flying head-on into the palm as it arrives
    palm_faces_approach_scale: float = 0.0  # reward per step at cosine 1, at the palm centre
    approach_radius: float = 0.3  # m, palm_faces_approach's weight ramps from 0 here to 1 at the palm centre
    # --- physics solver
    njmax: int = 160  # constraint rows per world
    nconmax: int = 48  # contacts per world
    solver_iterations: int = 20
    ls_iterations: int = 15
    # collision detection every this many substeps (1: before each); speculative contacts widen the gap to match,
    # up to scene.Physics's 5 cm cap: 2 needs a step of 2.7 ms or less (9 m/s x 2 x 2.5 ms = 4.5 cm; at the default
    # 3.33 ms, 6 cm: refused)
    collide_every: int = 1
    # friction cone of the MuJoCo solver; "pyramidal" is a throughput lever to measure (more rows, simpler Hessian)
    solver_cone: str = "elliptic"
    # --- depth camera (student phase): off by default; rendered only when on
    depth: bool = False  # render a depth image per world at every step into obs["depth"]
    depth_width: int = 64  # px
    depth_height: int = 64  # px
    depth_fov_deg: float = scene.CAMERA_FOV_DEG  # deg, vertical field of view (paper: 100)
    # m, robot base frame: the point the camera (at scene.CAMERA_POS, behind the robot) looks at; the default is level
    # (docs/depth_visibility.py: 99% of a full-range flight in view, 71% with the first aim, (0.6, 0, 0.35))
    depth_camera_target: tuple[float, float, float] = scene.CAMERA_TARGET
    depth_near: float = 0.1  # m, closer returns are clipped to this
    depth_far: float = 3.0  # m, misses and farther returns read this
    depth_noise: float = 0.005  # m, Gaussian noise std per pixel (augmentation)
    depth_dropout: float = 0.01  # share of pixels set to far at random (augmentation: sensor holes)
    # four numbers appended to obs["proprio"] (the student's input), as old and as noisy as the depth frame beside it:
    # "detect": where the depth frame puts the object, the centroid (m, robot base frame) of its pixels back-projected
    #   at their noisy depth, and whether it has any (1/0; 0, 0, 0 for the position when not). Its pixels are those
    #   a self-filter with the robot's model and a subtraction of the static scene would leave; here the ray tracer's
    #   hit shape says which, less the dropout holes and the returns past depth_far. Needs depth.
    # "oracle": the object's position as the teacher observes it (1 cm noise, same latency) and whether it has been
    #   thrown: a diagnosis, the student with perfect localisation, not a depth-only student.
    # "detect_vel", "oracle_vel": the same four, then the object's velocity (m/s, base frame) and whether it is known:
    #   for "detect_vel" a least-squares fit of a throw under nominal gravity through the last detect_vel_frames
    #   detections since the throw (what a tracker on the detections gives; it needs two; then the share of those
    #   frames that saw the object, 0 where the velocity is unknown), for "oracle_vel" the
    #   teacher's observed velocity (0.1 m/s noise) and the thrown flag
    # "none": obs["proprio"] is the robot's state alone
    proprio_object: str = "none"
    detect_vel_frames: int = 8  # control steps (20 ms each) of detections the "detect_vel" fit spans
    # "detect"/"detect_vel": the camera renders at this many (odd) times depth_width x depth_height per side; the
    # detection takes the object's pixels at that resolution (a small object is a few px of a 64x64 frame at 2 m),
    # the depth image keeps the centre pixel of each k x k block: the ray a render at the image's size casts (an even
    # k would shift the image a quarter pixel: 1-5 cm on the far floor), its noise and dropout drawn at the render's
    # resolution. 1: one render at the image's size
    detect_supersample: int = 1
    seed: int = 0
    # fields added after checkpoints were first written, and the value the older checkpoints' runs had
    # (models.dataclass_from_dict fills them in, as StudentNetCfg.PREDATED for the student's net)
    PREDATED: typing.ClassVar[dict] = {"overhand_pose": "palm_down", "arm_action": "joint",
                                       "depth_camera_target": scene.CAMERA_TARGET_FIRST, "object_friction_rule": "max",
                                       "object_solref": "variant_default", "proprio_object": "none"}

    def validate(self) -> None:
        def pair(name, lo=None, hi=None):
            v = getattr(self, name)
            if len(v) != 2 or not v[0] <= v[1]:
                raise ValueError(f"CatchEnvCfg.{name} must be (low, high) with low <= high, got {v!r}")
            if lo is not None and v[0] < lo or hi is not None and v[1] > hi:
                raise ValueError(f"CatchEnvCfg.{name} must lie in [{lo}, {hi}], got {v!r}")

        for name in ("target_x", "target_y", "target_z", "start_distance", "start_height", "speed",
                     "launch_angle_deg", "spin_deg_s", "object_mass_range", "object_friction_range",
                     "robot_mass_range", "pd_gain_range", "obs_latency_steps", "action_latency_steps"):
            pair(name)
        pair("speed", 0.0)
        pair("start_distance", 0.0)
        pair("obs_latency_steps", 0, 30)
        pair("action_latency_steps", 0, 30)
        for name in ("physics_dt", "episode_s", "hold_s", "hold_radius", "max_range", "approach_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"CatchEnvCfg.{name} must be > 0, got {getattr(self, name)!r}")
        if not math.isfinite(self.palm_faces_approach_scale):
            raise ValueError(f"CatchEnvCfg.palm_faces_approach_scale must be finite, got {self.palm_faces_approach_scale!r}")
        if self.overhand_success_threshold is not None and not 0.0 <= self.overhand_success_threshold <= 1.0:
            raise ValueError(f"CatchEnvCfg.overhand_success_threshold must be in [0, 1] or None, got "
                             f"{self.overhand_success_threshold!r}")
        if self.substeps < 1 or self.refresh_every < 1 or self.collide_every < 1:
            raise ValueError("CatchEnvCfg.substeps, refresh_every and collide_every must be >= 1")
        if self.object_solref not in ("authored", "variant_default"):
            raise ValueError(f"CatchEnvCfg.object_solref must be 'authored' or 'variant_default', got {self.object_solref!r}")
        if self.object_friction_rule not in ("object", "max"):
            raise ValueError(f"CatchEnvCfg.object_friction_rule must be 'object' or 'max', got {self.object_friction_rule!r}")
        if self.solver_cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"CatchEnvCfg.solver_cone must be 'elliptic' or 'pyramidal', got {self.solver_cone!r}")
        if self.collide_every * self.physics_dt * 9.0 > 0.05:  # the fastest throw must stay inside the speculative gap
            raise ValueError(f"CatchEnvCfg.collide_every x physics_dt = {self.collide_every * self.physics_dt} s lets a "
                             "9 m/s throw move more than the 5 cm speculative-contact gap between collision passes")
        if self.object_order not in ("random", "cycle"):
            raise ValueError(f"CatchEnvCfg.object_order must be 'random' or 'cycle', got {self.object_order!r}")
        if self.toss_table < 0:
            raise ValueError(f"CatchEnvCfg.toss_table must be >= 0, got {self.toss_table!r}")
        if self.toss_table and (self.toss_file or self.throw_curriculum or self.object_curriculum):
            raise ValueError("CatchEnvCfg.toss_table is drawn once at the start: it needs the curricula off and no "
                             "toss_file")
        if not 0.0 <= self.overhand_share <= 1.0:
            raise ValueError(f"CatchEnvCfg.overhand_share must be in [0, 1], got {self.overhand_share!r}")
        if self.overhand_pose not in ("palm_forward", "palm_down"):
            raise ValueError(f"CatchEnvCfg.overhand_pose must be 'palm_forward' or 'palm_down', got {self.overhand_pose!r}")
        if self.split not in ("train", "novel", "all"):
            raise ValueError(f"CatchEnvCfg.split must be 'train', 'novel' or 'all', got {self.split!r}")
        if not self.object_scales or min(self.object_scales) <= 0:
            raise ValueError(f"CatchEnvCfg.object_scales must be positive, got {self.object_scales!r}")
        if self.hold_s >= self.episode_s:
            raise ValueError("CatchEnvCfg.hold_s must be shorter than episode_s")
        if self.arm_action not in ("joint", "palm"):
            raise ValueError(f"CatchEnvCfg.arm_action must be 'joint' or 'palm', got {self.arm_action!r}")
        if self.hand_action != "absolute":
            raise ValueError(f"CatchEnvCfg.hand_action: only 'absolute' is implemented, got {self.hand_action!r}")
        if self.objects_start < 1:
            raise ValueError("CatchEnvCfg.objects_start must be >= 1")
        if self.proprio_object not in PROPRIO_OBJECT_SIZE:
            raise ValueError(f"CatchEnvCfg.proprio_object must be one of {sorted(PROPRIO_OBJECT_SIZE)}, "
                             f"got {self.proprio_object!r}")
        if self.proprio_object.startswith("detect") and not self.depth:
            raise ValueError(f"CatchEnvCfg.proprio_object={self.proprio_object!r} reads the depth frame: it needs depth=True")
        if self.detect_supersample < 1 or self.detect_supersample % 2 == 0 or \
                (self.detect_supersample > 1 and not self.proprio_object.startswith("detect")):
            raise ValueError(f"CatchEnvCfg.detect_supersample must be odd (1, 3, ...), and 1 unless proprio_object is "
                             f"'detect' or 'detect_vel', got {self.detect_supersample} with {self.proprio_object!r}")
        if self.detect_vel_frames < 2:
            raise ValueError(f"CatchEnvCfg.detect_vel_frames must be >= 2 (a velocity needs two detections), "
                             f"got {self.detect_vel_frames}")
        aim = [float(v) for v in self.depth_camera_target]
        if len(aim) != 3 or math.dist(aim, scene.CAMERA_POS) < 0.1:
            raise ValueError(f"CatchEnvCfg.depth_camera_target must be a point (x, y, z) in m at least 0.1 m from the "
                             f"camera at {scene.CAMERA_POS}, got {self.depth_camera_target!r}")


def saved_env_cfg(d: dict | None) -> dict:
    """A checkpoint's saved CatchEnvCfg dict with the fields it predates filled in as its run had them (so an older
    teacher is resumed and evaluated on the start poses it learned, not on today's defaults). None: the checkpoint
    saved none, so it predates them all."""
    return {**CatchEnvCfg.PREDATED, **(d or {})}


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate v by unit quaternions q (x, y, z, w), broadcasting over leading dims."""
    xyz, w = q[..., :3], q[..., 3:4]
    t = 2.0 * torch.cross(xyz, v, dim=-1)
    return v + w * t + torch.cross(xyz, t, dim=-1)


def quat_from_axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    half = 0.5 * angle.unsqueeze(-1)
    return torch.cat([axis * torch.sin(half), torch.cos(half)], dim=-1)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], -1)


def solve_launch_velocity(start: torch.Tensor, target: torch.Tensor, gravity: torch.Tensor, flight_time: torch.Tensor):
    """Velocity that carries a point from `start` through `target` in `flight_time` under `gravity`."""
    return (target - start - 0.5 * gravity * flight_time.unsqueeze(-1) ** 2) / flight_time.unsqueeze(-1)


def reward_scales(cfg: CatchEnvCfg) -> dict[str, float]:
    """Table I's scales (rewards.REWARD_SCALES) plus the terms of ours (rewards.EXTRA_TERMS) that cfg switches on
    with a non-zero <name>_scale."""
    extra = {name: getattr(cfg, f"{name}_scale") for name in rewards.EXTRA_TERMS}
    return {**rewards.REWARD_SCALES, **{name: scale for name, scale in extra.items() if scale != 0}}


class CatchEnv:
    """See the module docstring. Interface: reset(), step(actions), state_dict(), load_state_dict()."""

    def __init__(self, num_envs: int, device: str = "cuda:0", cfg: CatchEnvCfg | None = None):
        self.cfg = cfg = cfg or CatchEnvCfg()
        cfg.validate()
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        wp.config.enable_backward = False
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.wp_device = "cpu" if self.device.type == "cpu" else f"cuda:{self.device.index or 0}"
        self.stream = torch.cuda.Stream(self.device) if self.device.type == "cuda" else None
        with self._on_stream():
            self._build()

    # ------------------------------------------------------------------------------------------
    # construction
    # ------------------------------------------------------------------------------------------
    def _on_stream(self):
        if self.stream is None:
            return _NullCtx()
        return _StreamCtx(self.stream)

    def _build(self):
        cfg, N, dev = self.cfg, self.num_envs, self.device
        objects, base_dir = scene.load_objects(cfg.manifest, None if cfg.split == "all" else cfg.split)
        self.objects = objects
        self.object_names = [o["name"] for o in objects]
        self.scene = scene.build_scene(N, objects, tuple(cfg.object_scales), base_dir=base_dir, device=self.wp_device,
                                       object_priority=1 if cfg.object_friction_rule == "object" else 0,
                                       object_solref=cfg.object_solref == "authored")
        self.physics = scene.Physics(
            self.scene, dt=cfg.physics_dt, substeps=cfg.substeps, njmax=cfg.njmax, nconmax=cfg.nconmax,
            iterations=cfg.solver_iterations, ls_iterations=cfg.ls_iterations, collide_every=cfg.collide_every,
            cone=cfg.solver_cone,
            graph=True,
        )
        sc, model, ph = self.scene, self.scene.model, self.physics
        self.control_dt = cfg.physics_dt * cfg.substeps
        # steps from launch to the time limit; a whole episode adds the wait (< refresh_every steps)
        self.flight_and_hold_steps = int(round(cfg.episode_s / self.control_dt))
        self.max_episode_steps = self.flight_and_hold_steps + cfg.refresh_every
        self.hold_steps = int(round(cfg.hold_s / self.control_dt))
        self.num_actions = scene.NUM_ROBOT_DOFS
        nq, nd, nb = sc.coords_per_world, sc.dofs_per_world, sc.bodies_per_world
        self.nq, self.nd, self.nb = nq, nd, nb
        self.gen = torch.Generator(device=dev)
        self.gen.manual_seed(cfg.seed)

        # zero-copy views of the Warp state (the captured graph always ends in physics.state_0)
        self.q = wp.to_torch(ph.state_0.joint_q).view(N, nq)
        self.qd = wp.to_torch(ph.state_0.joint_qd).view(N, nd)
        self.body_q = wp.to_torch(ph.state_0.body_q).view(N, nb, 7)
        self.target = wp.to_torch(ph.control.joint_target_q).view(N, nq)
        self.contact_force = wp.to_torch(ph.sensor.force_matrix).view(N, ph.n_cols, 3)
        self.contact_friction = wp.to_torch(ph.sensor.force_matrix_friction).view(N, ph.n_cols, 3)
        self.contact_pos = wp.to_torch(ph.sensor.position_matrix).view(N, ph.n_cols, 3)
        self.actuator_force = wp.to_torch(ph.observables.qfrc_actuator).view(N, nd)
        self.overflow = wp.to_torch(ph.observables.overflow)
        self.gravity_view = wp.to_torch(model.gravity)
        self.body_mass_view = wp.to_torch(model.body_mass).view(N, nb)
        self.body_inv_mass_view = wp.to_torch(model.body_inv_mass).view(N, nb)
        self.body_inertia_view = wp.to_torch(model.body_inertia).view(N, nb, 3, 3)
        self.body_inv_inertia_view = wp.to_torch(model.body_inv_inertia).view(N, nb, 3, 3)
        self.shape_mu_view = wp.to_torch(model.shape_material_mu).view(-1)
        self.ke_view = wp.to_torch(model.joint_target_ke).view(N, nd)
        self.kd_view = wp.to_torch(model.joint_target_kd).view(N, nd)
        self.nominal_ke = self.ke_view.clone()
        self.nominal_kd = self.kd_view.clone()
        self.nominal_robot_mass = self.body_mass_view[:, : sc.body["object"]].clone()
        self.nominal_robot_inertia = self.body_inertia_view[:, : sc.body["object"]].clone()
        self.joint_lower = wp.to_torch(model.joint_limit_lower).view(N, nd)[0, :22].clone()
        self.joint_upper = wp.to_torch(model.joint_limit_upper).view(N, nd)[0, :22].clone()
        self.joint_speed = wp.to_torch(model.joint_velocity_limit).view(N, nd)[0, :22].clone()

        # contact columns: 0 = floor, then robot shapes; classify robot shapes as inner hand (catching
        # surfaces: palm face, phalanges, pads) or outer (palm back, adapter, arm links)
        shape_body = model.shape_body.numpy()
        shape_type = model.shape_type.numpy()
        shape_tf = model.shape_transform.numpy()
        hand_bodies = set(range(sc.body["link6"] + 1, sc.body["object"]))
        inner, outer = [], []
        for col, shape in enumerate(ph.robot_shape_order, start=1):
            b = shape_body[shape] % nb
            is_palm_face = b == sc.body["palm"] and shape_type[shape] == int(newton.GeoType.BOX) and shape_tf[shape][2] > scene.ADAPTER_THICKNESS + 0.01
            (inner if (b in hand_bodies or is_palm_face) else outer).append(col)
        self.inner_cols = torch.tensor(inner, device=dev)
        self.outer_cols = torch.tensor(outer, device=dev)
        # object rows for friction randomisation: the object's shape rows in every world
        obj_shape_rows = [i for i, b in enumerate(shape_body) if b >= 0 and b % nb == sc.body["object"]]
        self.obj_shape_rows = torch.tensor(obj_shape_rows, device=dev).view(N, -1)
        self.object_body_index = wp.array((np.arange(N) * nb + sc.body["object"]).astype(np.int32), dtype=wp.int32, device=self.wp_device)
        self.variant_request = torch.full((N,), -1, dtype=torch.int32, device=dev)

        # named frames: palm centre (+z = palm normal) and the four fingertip pads
        self.palm_body = sc.body["palm"]
        self.palm_offset = torch.tensor(sc.frames["palm_center"][1], device=dev)
        self.tip_bodies = torch.tensor([sc.body[f"{f}_tip"] for f in scene.FINGERS], device=dev)
        self.tip_offsets = torch.tensor([sc.frames[f"{f}_fingertip"][1] for f in scene.FINGERS], device=dev)

        # object properties per variant (for privileged observations)
        scales = torch.tensor([s for _, s in sc.variants], device=dev)
        bbox = torch.tensor([objects[i]["bbox"] for i, _ in sc.variants], device=dev, dtype=torch.float32)
        self.variant_object = torch.tensor([i for i, _ in sc.variants], device=dev)
        self.variant_scale = scales
        self.variant_bbox = bbox * scales.unsqueeze(-1)
        self.variant_mass = torch.tensor([objects[i]["mass"] * s**3 for i, s in sc.variants], device=dev)
        self.num_scales = len(cfg.object_scales)

        # per-world episode state
        z = lambda *s, dtype=torch.float32: torch.zeros(*s, device=dev, dtype=dtype)  # noqa: E731
        self.episode_step = z(N, dtype=torch.long)
        self.waiting = torch.ones(N, dtype=torch.bool, device=dev)
        self.throw_holds = z(N, dtype=torch.long)  # refreshes a waiting world still lets pass before its throw
        self._notify_graph, self._notify_flags = None, None  # cfg.capture_refresh: the captured notification
        self.variant = torch.zeros(N, dtype=torch.long, device=dev)
        self.mode = z(N)  # 1 = overhand
        self.obj_mass = z(N)
        self.obj_mu = z(N)
        self.robot_mass_scale = torch.ones(N, device=dev)
        # constants of the step, made once: a torch.tensor(list) on the GPU is a host-to-device copy every call
        self.nominal_gravity = torch.tensor([0.0, 0.0, -9.81], device=dev)
        self.z_axis = torch.tensor([0.0, 0.0, 1.0], device=dev).expand(N, 3)
        self.parked_pose = torch.tensor([0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 1.0], device=dev).expand(N, 7)
        self.arm_home_underhand = torch.tensor(scene.ARM_HOME_UNDERHAND, device=dev, dtype=torch.float32)
        overhand_home = scene.ARM_HOME_OVERHAND if cfg.overhand_pose == "palm_forward" else scene.ARM_HOME_PALM_DOWN
        self.arm_home_overhand = torch.tensor(overhand_home, device=dev, dtype=torch.float32)
        self.gravity = self.nominal_gravity.repeat(N, 1)
        self.obs_latency = z(N, dtype=torch.long)
        self.act_latency = z(N, dtype=torch.long)
        self.toss_start = z(N, 3)
        self.toss_vel = z(N, 3)
        self.toss_spin = z(N, 3)
        self.toss_target = z(N, 3)
        self.held_steps = z(N, dtype=torch.long)
        self.tosses_planned = torch.zeros((), dtype=torch.long, device=dev)  # tosses begun, over all worlds
        self.toss_index = z(N, dtype=torch.long)  # each world's current toss in launch order (its row of toss_table)
        # the episodes reset() begins all start together, so their short (failed) ones end first; counted, they
        # would pull the curricula's success EMAs down for a few updates after every start and resume (seen on the
        # GPU: 0.47 -> 0.18 and back within 10 updates), so the curricula leave this first generation out
        self.first_generation = z(N, dtype=torch.bool)
        self.prev_action = z(N, self.num_actions)
        self.reward_scales = reward_scales(cfg)
        self.prev_palm_pos = z(N, 3)  # for the palm's velocity over the last control step (palm_faces_approach)
        self.episode_sums = {k: z(N) for k in self.reward_scales}
        self.episode_sums["total"] = z(N)
        self.toss_list = None
        if cfg.toss_file:
            self.toss_list = load_tosses(cfg.toss_file, self.object_names, cfg.object_scales)
            count = self.toss_list["start"].shape[0]
            if count < N:
                raise ValueError(f"{cfg.toss_file}: {count} tosses for {N} worlds")

        # curricula, one track per throw mode (index 0 underhand, 1 overhand; the same values in both unless
        # cfg.curriculum_per_mode)
        self.mode_throw_stage = [float(cfg.throw_stage_start if cfg.throw_curriculum else 1.0)] * 2
        self.mode_objects_unlocked = [int(min(cfg.objects_start, len(objects)) if cfg.object_curriculum else len(objects))] * 2
        self.mode_success_ema = [0.0, 0.0]
        self.mode_stage_episodes = [0, 0]
        self.toss_rows = self._draw_toss_table(cfg.toss_table) if cfg.toss_table else None
        # finished / successful episodes of the unlocked objects since the last refresh, per mode (device counters)
        self._cur_n = torch.zeros(2, device=dev)
        self._cur_s = torch.zeros(2, device=dev)
        self.total_episodes = 0
        self.total_blowups = 0

        # observation pipeline: latency ring buffers
        self.hist_len = max(cfg.obs_latency_steps[1], cfg.action_latency_steps[1]) + 2
        self.t = 0
        # where each quantity sits in obs["policy"] / obs["critic"] (the order _observe writes; obs["proprio"] is the
        # part up to "mode") and the factor it is stored at: for scripted policies and analysis (obs_field); the
        # networks read the flat vector
        layout = (("joint_pos", 22, 1.0), ("joint_vel", 22, 0.1), ("prev_action", 22, 1.0), ("palm_pos", 3, 1.0),
                  ("palm_quat", 4, 1.0), ("mode", 1, 1.0), ("obj_pos", 3, 1.0), ("obj_quat", 4, 1.0),
                  ("obj_vel", 3, 0.2), ("obj_angvel", 3, 0.1), ("obj_minus_palm", 3, 1.0), ("tip_dist", 4, 1.0),
                  ("gravity", 3, 0.1), ("obs_latency_s", 1, 5.0), ("obj_scale", 1, 1.0), ("obj_mu", 1, 1.0),
                  ("obj_mass", 1, 5.0), ("robot_mass_scale", 1, 1.0), ("obj_bbox", 3, 10.0), ("thrown", 1, 1.0),
                  ("episode_frac", 1, 1.0))
        self.obs_fields, at = {}, 0
        for name, size, factor in layout:
            self.obs_fields[name] = (at, at + size, factor)
            at += size
        self.obs_dims = {"proprio": self.obs_fields["mode"][1], "policy": at, "critic": at}
        self.obs_hist = {k: z(self.hist_len, N, d) for k, d in self.obs_dims.items() if k != "critic"}
        object_size = PROPRIO_OBJECT_SIZE[cfg.proprio_object]
        if object_size:  # obs["proprio"] = the robot's state, then the object's numbers
            self.obs_hist["proprio_object"] = z(self.hist_len, N, object_size)
            self.obs_dims["proprio"] += object_size
        if cfg.proprio_object == "detect_vel":  # the last detections since the throw, undelayed, slot t % frames
            self.detect_window = z(cfg.detect_vel_frames, N, 4)
        if cfg.depth:
            self._build_camera()
        self.act_hist = z(self.hist_len, N, self.num_actions)
        self.arange = torch.arange(N, device=dev)

    def _build_camera(self):
        """Newton's batched ray-traced camera at the fixed pose behind the robot, one view per world."""
        cfg, N = self.cfg, self.num_envs
        k = cfg.detect_supersample
        W, H = cfg.depth_width * k, cfg.depth_height * k  # the render's size; the image's is depth_width x height
        self.camera = newton.sensors.SensorCamera(self.scene.model, load_textures=False)
        self.camera_rays = newton.sensors.SensorCamera.compute_camera_rays_pinhole(
            W, H, camera_fov=math.radians(cfg.depth_fov_deg), device=self.wp_device)
        self.camera_tf = wp.array([scene.camera_xform(tuple(cfg.depth_camera_target))] * N, dtype=wp.transformf,
                                  device=self.wp_device)
        self.depth_image = self.camera.allocate_image_depth_forward(N, W, H)
        self.depth_view = wp.to_torch(self.depth_image)
        self.obs_dims["depth"] = (1, cfg.depth_height, cfg.depth_width)
        # delayed like every other observation; float16 halves the ring buffer (2 bytes/px)
        self.depth_hist = torch.zeros(self.hist_len, N, cfg.depth_height, cfg.depth_width, dtype=torch.float16,
                                      device=self.device)
        self.shape_index_image = None
        if cfg.proprio_object.startswith("detect"):
            self.shape_index_image = self.camera.allocate_image_shape_index(N, W, H)
            self.shape_index_view = wp.to_torch(self.shape_index_image)
            # hit shape -> is it an object's; a miss (0xFFFFFFFF) reads the extra last entry
            shape_count = self.scene.model.shape_count
            self.shape_is_object = torch.zeros(shape_count + 1, dtype=torch.bool, device=self.device)
            self.shape_is_object[self.obj_shape_rows.flatten()] = True
            # a pixel's ray scaled to unit forward depth: the point at planar depth d is d x this (camera frame,
            # looking along -z), so a centroid is one weighted sum over the pixels
            rays = wp.to_torch(self.camera_rays)[:, :, 0, 1].to(self.device)  # (H, W, 3) directions
            self.ray_per_forward_m = rays / (-rays[..., 2:3])
            cam = self.camera_tf.numpy()[0]
            self.camera_pos = torch.tensor(cam[:3], dtype=torch.float32, device=self.device)
            self.camera_quat = torch.tensor(cam[3:], dtype=torch.float32, device=self.device)

    def render_depth(self) -> torch.Tensor:
        """Planar depth in m, (N, H, W) (k times each side at detect_supersample k: the image is taken from it),
        clipped to [near, far]; misses read far. With proprio_object "detect" the same render also writes the hit
        shape of every pixel (self.shape_index_view)."""
        cfg = self.cfg
        state = self.physics.state_0
        self.scene.model.bvh_refit_shapes(state)
        self.camera.update(state, self.camera_tf, self.camera_rays, forward_depth_image=self.depth_image,
                           shape_index_image=self.shape_index_image)
        d = self.depth_view
        return torch.where(d > 0, d.clamp(cfg.depth_near, cfg.depth_far), torch.full_like(d, cfg.depth_far))

    def detect_object(self, depth: torch.Tensor, holes: torch.Tensor) -> torch.Tensor:
        """(N, 4): the centroid (m, robot base frame) of the object's pixels of the last render, back-projected at
        `depth` (the noisy frame, (N, H, W) m), and 1 where it has any; 0, 0, 0, 0 where it has none. Its pixels: hit
        the object, within depth_far, not a dropout hole."""
        raw = self.depth_view
        hit = self.shape_index_view.to(torch.int64).clamp(max=self.shape_is_object.numel() - 1)
        mask = self.shape_is_object[hit] & (raw > 0) & (raw < self.cfg.depth_far) & ~holes
        weight = mask.float()
        count = weight.sum((1, 2))
        centroid_cam = torch.einsum("nhw,hwc->nc", weight * depth, self.ray_per_forward_m) / count.clamp_min(1).unsqueeze(-1)
        centroid = quat_rotate(self.camera_quat.expand(depth.shape[0], 4), centroid_cam) + self.camera_pos
        seen = (count > 0).float().unsqueeze(-1)
        return torch.cat([centroid * seen, seen], -1)

    def track_object(self, detection: torch.Tensor, tracking: torch.Tensor) -> torch.Tensor:
        """(N, 4): the object's velocity now (m/s, base frame) and, where it is known, the share of the frames that
        saw the object (0 where not known), from the last cfg.detect_vel_frames detections (`detection`, (N, 4) from
        detect_object, joins them): the weighted least-squares fit of p(tau) = p0 + v tau + g tau^2 / 2 (nominal
        gravity, tau <= 0 the detections' ages), weights 1 where seen. Where `tracking` (N, 1) is 0 (before the
        throw, or the episode's first step, reset() included) the world's detections are dropped, so a new throw
        never borrows the last episode's; the velocity is known once two seen detections are in the window."""
        window = self.detect_window
        window.mul_(tracking.unsqueeze(0))
        frames = window.shape[0]
        window[self.t % frames] = detection * tracking
        age_steps = (self.t - torch.arange(frames, device=self.device)) % frames
        tau = (-age_steps.float() * self.control_dt).view(frames, 1, 1)  # s, (K, 1, 1)
        weight = window[..., 3:4]  # (K, N, 1)
        ballistic = window[..., :3] - 0.5 * self.nominal_gravity * tau ** 2  # p0 + v tau where the fit holds
        count = weight.sum(0)  # (N, 1)
        tau_mean = (weight * tau).sum(0) / count.clamp_min(1.0)
        pos_mean = (weight * ballistic).sum(0) / count.clamp_min(1.0)
        tau_dev = weight * (tau - tau_mean)  # (K, N, 1), zero where unseen
        spread = (tau_dev * (tau - tau_mean)).sum(0)  # s^2, 0 unless two seen detections differ in age
        known = (spread > 1e-8).float()
        velocity = (tau_dev * (ballistic - pos_mean)).sum(0) / spread.clamp_min(1e-8) * known
        return torch.cat([velocity, known * count / frames], -1)  # how sure: the share of the frames that saw it

    # ------------------------------------------------------------------------------------------
    # public interface
    # ------------------------------------------------------------------------------------------
    def reset(self, stagger: bool = False) -> dict:
        """Begin an episode in every world and return the first observation. stagger: hold each world's first throw
        back by a random number of refreshes, 0 to one episode's worth (ceil(max_episode_steps / refresh_every) - 1;
        info["held_back"] marks a world until the refresh before its throw), so that episodes end at every phase from
        the start; off, every world is thrown now."""
        if stagger and self.toss_list is not None:
            raise ValueError("reset(stagger=True) with replayed tosses (cfg.toss_file): the tosses are thrown in order")
        if self.toss_list is not None:  # replayed tosses: the same noise and latencies on every replay
            self.gen.manual_seed(self.cfg.seed)
        if self.toss_list is not None or self.toss_rows is not None:  # a replay or a toss table starts at its first
            self.tosses_planned.zero_()
        with self._on_stream():
            self.act_hist.zero_()  # no action of an earlier run may reach this one through the latency buffer
            all_worlds = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
            self.first_generation = all_worlds.clone()
            self._begin_wait(all_worlds)
            # the history's slots hold the wait before the throw, as they do after every other episode: filled with
            # the launch frame, a policy would see the object sitting still at its start for a latency's worth of
            # steps (the position-only student caught 25% of its first episodes against 33% of later ones)
            rng = self.gen.get_state()  # the wait's frames draw no randomness of their own: the tosses and noise
            self._observe(fill_history=True)  # after a reset stay those of the runs before this wait was added
            self.gen.set_state(rng)
            if stagger:
                periods = -(-self.max_episode_steps // self.cfg.refresh_every)
                self.throw_holds = torch.randint(0, periods, (self.num_envs,), device=self.device, generator=self.gen)
            else:
                self.throw_holds.zero_()
            self._refresh(force=True)
            obs = self._observe()  # the launch frame in its slot; what it returns is a latency old: the wait
        self._join()
        return obs

    def step(self, actions: torch.Tensor):
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must be ({self.num_envs}, {self.num_actions}), got {tuple(actions.shape)}")
        with self._on_stream():
            if self.stream is not None:
                self.stream.wait_stream(torch.cuda.current_stream(self.device))
            actions = actions.to(self.device, torch.float32).clamp(-1.0, 1.0)
            self._apply_actions(actions)
            self.physics.step()
            self.t += 1
            self.episode_step += 1
            out = self._post_step(actions)
        self._join()
        return out

    # the curriculum seen as one: the least advanced mode's stage and object set, the mean success rate; setting a
    # value sets both modes
    @property
    def throw_stage(self) -> float:
        return min(self.mode_throw_stage)

    @throw_stage.setter
    def throw_stage(self, value: float) -> None:
        self.mode_throw_stage = [float(value)] * 2

    @property
    def objects_unlocked(self) -> int:
        return min(self.mode_objects_unlocked)

    @objects_unlocked.setter
    def objects_unlocked(self, value: int) -> None:
        self.mode_objects_unlocked = [int(value)] * 2

    @property
    def success_ema(self) -> float:
        return sum(self.mode_success_ema) / 2

    def state_dict(self) -> dict:
        return {
            "throw_stage": list(self.mode_throw_stage),  # [underhand, overhand]
            "objects_unlocked": list(self.mode_objects_unlocked),
            "success_ema": list(self.mode_success_ema),
            "stage_episodes": list(self.mode_stage_episodes),
            "total_episodes": int(self.total_episodes),
            "total_blowups": int(self.total_blowups),
            "rng": self.gen.get_state().cpu() if self.device.type == "cpu" else self.gen.get_state(),
        }

    def load_state_dict(self, d: dict) -> None:
        both = lambda v, cast: [cast(x) for x in v] if isinstance(v, (list, tuple)) else [cast(v)] * 2  # noqa: E731
        # checkpoints before the per-mode curricula hold one number each: both modes start from it
        self.mode_throw_stage = both(d["throw_stage"], float)
        self.mode_objects_unlocked = both(d["objects_unlocked"], int)
        self.mode_success_ema = both(d["success_ema"], float)
        self.mode_stage_episodes = both(d["stage_episodes"], int)
        self.total_episodes = int(d["total_episodes"])
        self.total_blowups = int(d.get("total_blowups", 0))
        if "rng" in d:
            state = d["rng"].cpu() if isinstance(d["rng"], torch.Tensor) else torch.tensor(d["rng"], dtype=torch.uint8)
            try:
                self.gen.set_state(state)
            except RuntimeError:  # saved on another kind of device (a CUDA generator's state does not fit a CPU one)
                print("note: the saved toss RNG belongs to another device type; tosses continue from this env's seed",
                      file=sys.stderr)

    def curriculum(self) -> dict:
        out = {"throw_stage": self.throw_stage, "objects_unlocked": float(self.objects_unlocked),
               "success_ema": self.success_ema}
        for i, mode in enumerate(MODE_NAMES):
            out.update({f"throw_stage/{mode}": self.mode_throw_stage[i],
                        f"objects_unlocked/{mode}": float(self.mode_objects_unlocked[i]),
                        f"success_ema/{mode}": self.mode_success_ema[i]})
        return out

    # ------------------------------------------------------------------------------------------
    # frames and measures
    # ------------------------------------------------------------------------------------------
    def frames(self):
        """Palm centre, palm normal, fingertip pads (N, 4, 3), object pos/quat, from the true state."""
        palm = self.body_q[:, self.palm_body]
        palm_pos = palm[:, :3] + quat_rotate(palm[:, 3:], self.palm_offset.expand(self.num_envs, 3))
        palm_normal = quat_rotate(palm[:, 3:], self.z_axis)
        tips = self.body_q[:, self.tip_bodies]  # (N, 4, 7)
        tip_pos = tips[..., :3] + quat_rotate(tips[..., 3:], self.tip_offsets.expand(self.num_envs, 4, 3))
        obj = self.body_q[:, self.scene.body["object"]]
        return palm_pos, palm_normal, tip_pos, obj[:, :3], obj[:, 3:], palm

    def reward_terms(self, actions: torch.Tensor, frames=None, obj_palm_dist=None) -> dict:
        """Raw (unscaled) Table I terms from the true state, zero for waiting worlds."""
        cfg = self.cfg
        if frames is None:
            palm_pos, palm_normal, tip_pos, obj_pos, _, _ = self.frames()
        else:
            palm_pos, palm_normal, tip_pos, obj_pos = frames
        dist = (obj_pos - palm_pos).norm(dim=-1) if obj_palm_dist is None else obj_palm_dist
        active = ~self.waiting
        inner_f = self.contact_force[:, self.inner_cols]
        normal_f = inner_f - self.contact_friction[:, self.inner_cols]
        # the force on the object points into it: that is the contact normal the hand pushes along
        normal_dir = normal_f / normal_f.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        contact_active = normal_f.norm(dim=-1) > 0.05
        char_length = self.variant_bbox[self.variant].max(dim=-1).values.clamp_min(0.01)
        terms = {
            "alive": rewards.alive(active),
            "episode_length": rewards.episode_length(self.episode_step.float() * active, self.flight_and_hold_steps),
            "torques": rewards.torques(self.actuator_force[:, :22]),
            "palm_to_obj_perp": rewards.palm_to_obj_perp(palm_pos, palm_normal, obj_pos),
            "action_rate": rewards.action_rate(actions, self.prev_action),
            "outer_hand_contact": rewards.outer_hand_contact(self.contact_force[:, self.outer_cols]),
            "fingertip_palm_norm": rewards.fingertip_palm_norm(tip_pos, palm_pos, dist, cfg.open_dist, cfg.grasp_radius),
            "force_closure": rewards.force_closure(self.contact_pos[:, self.inner_cols], normal_dir, contact_active, obj_pos,
                                                   cfg.mu_force_closure, cfg.torsional_mu, char_length,
                                                   num_dirs=cfg.fc_num_dirs, refine_iters=cfg.fc_refine_iters,
                                                   polish_iters=0 if cfg.fc_refine_iters == 0 else 6),
            "fingertip_obj_dist": rewards.fingertip_obj_dist(tip_pos, obj_pos),
            "obj_palm_dist": rewards.obj_palm_dist(palm_pos, obj_pos),
        }
        if "palm_faces_approach" in self.reward_scales:
            palm_vel = (palm_pos - self.prev_palm_pos) / self.control_dt
            terms["palm_faces_approach"] = rewards.palm_faces_approach(palm_pos, palm_normal, obj_pos, self.qd[:, 22:25],
                                                                       palm_vel, cfg.approach_radius)
        return {k: v * active for k, v in terms.items()}

    def success(self, obj_palm_dist: torch.Tensor, floor_contact: torch.Tensor) -> torch.Tensor:
        """THE success test: the object has been in the hand (centre within hold_radius of the palm
        centre, not touching the floor) on every one of the last hold_steps control steps."""
        in_hand = (obj_palm_dist < self.cfg.hold_radius) & ~floor_contact & ~self.waiting
        self.held_steps = torch.where(in_hand, self.held_steps + 1, torch.zeros_like(self.held_steps))
        return self.held_steps >= self.hold_steps

    # ------------------------------------------------------------------------------------------
    # step internals
    # ------------------------------------------------------------------------------------------
    def _apply_actions(self, actions: torch.Tensor):
        cfg = self.cfg
        self.act_hist[self.t % self.hist_len] = actions
        idx = (self.t - self.act_latency) % self.hist_len
        delayed = self.act_hist[idx, self.arange]
        if cfg.arm_action == "palm":
            arm_step = self._palm_ik(delayed[:, :6]) * self.control_dt
        else:
            arm_step = delayed[:, :6] * self.joint_speed[:6] * cfg.arm_action_scale * self.control_dt
        arm_target = self.target[:, :6] + arm_step
        lo, hi = self.joint_lower, self.joint_upper
        hand_goal = lo[6:] + 0.5 * (delayed[:, 6:] + 1.0) * (hi[6:] - lo[6:])
        max_hand_step = self.joint_speed[6:] * self.control_dt
        hand_target = self.target[:, 6:22] + (hand_goal - self.target[:, 6:22]).clamp(-max_hand_step, max_hand_step)
        new_target = torch.cat([arm_target, hand_target], 1).clamp(lo, hi)
        # a waiting world holds its start pose
        self.target[:, :22] = torch.where(self.waiting.unsqueeze(-1), self.target[:, :22], new_target)

    def palm_jacobian(self) -> torch.Tensor:
        """(N, 6, 6): the palm centre's linear velocity (rows 0-2) and the palm's angular velocity (rows 3-5), world
        frame, per arm joint velocity, at the current state (Newton's eval_jacobian gives the palm body's centre-of-
        mass twist; the linear rows are moved to the palm centre)."""
        ph, model = self.physics, self.scene.model
        if getattr(self, "_jac", None) is None:  # made on first use: only the "palm" action needs it
            self._jac = newton.eval_jacobian(model, ph.state_0)
            self._jac_S = wp.zeros(model.joint_dof_count, dtype=wp.spatial_vector, device=self.wp_device)
            starts = model.articulation_start.numpy()
            robots = np.nonzero(np.diff(starts) == np.diff(starts).max())[0]  # the 22-joint articulation per world
            child = model.joint_child.numpy()[starts[robots[0]]:starts[robots[0] + 1]]
            self._jac_robots = torch.as_tensor(robots, device=self.device)
            self._jac_row = 6 * int(np.nonzero(child == self.palm_body)[0][0])  # the palm's link in its articulation
            palm_com = wp.to_torch(model.body_com).view(self.num_envs, -1, 3)[:, self.palm_body]
            self._com_to_palm_centre = self.palm_offset - palm_com  # (N, 3), palm body frame
        newton.eval_jacobian(model, ph.state_0, J=self._jac, joint_S_s=self._jac_S)
        J = wp.to_torch(self._jac)[self._jac_robots, self._jac_row:self._jac_row + 6, :6]  # (N, 6, 6): v_com, w
        r = quat_rotate(self.body_q[:, self.palm_body, 3:], self._com_to_palm_centre)  # COM -> palm centre, world
        lin = J[:, :3] + torch.cross(J[:, 3:], r.unsqueeze(-1).expand(-1, 3, 6), dim=1)  # v + w x r, per column
        return torch.cat([lin, J[:, 3:]], 1)

    def _palm_ik(self, palm_action: torch.Tensor) -> torch.Tensor:
        """Arm joint velocities (N, 6) rad/s for a palm twist action (N, 6) in [-1, 1]: weighted damped least
        squares, then each joint clipped to its published speed."""
        cfg = self.cfg
        w = cfg.ik_rotation_weight
        twist = torch.cat([palm_action[:, :3] * cfg.palm_speed, palm_action[:, 3:] * cfg.palm_rate * w], 1)
        J = self.palm_jacobian()
        J = torch.cat([J[:, :3], J[:, 3:] * w], 1)
        damped = J @ J.transpose(1, 2) + cfg.ik_damping**2 * torch.eye(6, device=J.device)
        # solve_ex: solve's singularity check would be a host sync every step (damped is positive definite anyway)
        qd = (J.transpose(1, 2) @ torch.linalg.solve_ex(damped, twist.unsqueeze(-1))[0]).squeeze(-1)
        return torch.maximum(torch.minimum(qd, self.joint_speed[:6]), -self.joint_speed[:6])

    def hand_action_for(self, hand_q) -> torch.Tensor:
        """The hand's 16 action entries that hold it at joint angles hand_q (rad): the inverse of the absolute map
        in _apply_actions (scripted policies, tests)."""
        lo, hi = self.joint_lower[6:], self.joint_upper[6:]
        return 2 * (torch.as_tensor(hand_q, dtype=torch.float32, device=lo.device) - lo) / (hi - lo) - 1

    def _post_step(self, actions: torch.Tensor):
        cfg, N = self.cfg, self.num_envs
        palm_pos, palm_normal, tip_pos, obj_pos, obj_quat, palm = self.frames()
        # the sensor reports the last substep only, so a quick bounce can slip past it: an object whose
        # centre is lower than its smallest half-size (+1 cm) is on the floor too
        floor_force = self.contact_force[:, 0].norm(dim=-1)
        low = obj_pos[:, 2] < self.variant_bbox[self.variant].min(dim=-1).values + 0.01
        floor_contact = (floor_force > cfg.floor_contact_force) | low
        dist = (obj_pos - palm_pos).norm(dim=-1)
        ok = self.success(dist, floor_contact)

        finite = torch.isfinite(self.q).all(-1) & torch.isfinite(self.qd).all(-1)
        causes = torch.stack((~finite,  # in BLOWUP_CAUSES' order (a NaN compares False below)
                              self.qd[:, :6].abs().amax(-1) > cfg.blowup_speed,
                              self.qd[:, 6:22].abs().amax(-1) > cfg.blowup_speed,
                              self.qd[:, 22:25].norm(dim=-1) > cfg.blowup_object_speed,
                              self.qd[:, 25:28].norm(dim=-1) > cfg.blowup_object_spin))
        blowup = causes.any(0)
        was_waiting = self.waiting.clone()
        terms = self.reward_terms(actions, (palm_pos, palm_normal, tip_pos, obj_pos), dist)
        # a world that blew up earns nothing this step, and its NaNs must not reach the learner
        terms = {k: torch.where(blowup, torch.zeros_like(v), v) for k, v in terms.items()}
        active = ~self.waiting
        reward, scaled = rewards.compute(terms, self.reward_scales)
        for k, v in scaled.items():
            self.episode_sums[k] += v
        self.episode_sums["total"] += reward
        self.prev_action = actions
        self.prev_palm_pos = palm_pos

        # episode ends
        far = (obj_pos.norm(dim=-1) > cfg.max_range) | (obj_pos[:, 0] < -1.0)
        time_out = (self.episode_step >= self.flight_and_hold_steps) & active
        dropped = (floor_contact | far) & active
        done = (dropped | time_out | blowup) & ~(self.waiting & ~blowup)
        success = ok & done & ~blowup & ~dropped
        info = {
            "time_out": time_out & done,
            "success": success,
            "blowups": blowup.sum(),
            "blowup": blowup,  # per world: reset this step because its physics went non-finite or too fast
            "blowup_causes": causes.sum(-1),  # worlds per BLOWUP_CAUSES entry this step (one world may have several)
            "episode": {k: v.clone() for k, v in self.episode_sums.items()},
            "object": self.variant_object[self.variant].clone(),
            "scale": self.variant_scale[self.variant].clone(),
            "mode": self.mode.clone(),
            "overflow": (self.overflow[:N] & _CAPACITY_BITS).ne(0).sum(),
            # world-steps whose constraint solve stopped at its iteration cap (CatchEnvCfg.solver_iterations) unconverged
            "solver_unconverged": (self.overflow[:N] & _ITERATIONS_BIT).ne(0).sum(),
            "waiting": was_waiting,  # worlds whose step fell in the wait before a throw (actions had no effect)
        }
        info["episode"]["length"] = self.episode_step.float()
        self._update_curriculum(done & ~blowup & ~self.first_generation, success, self.variant_object[self.variant],
                                self.mode)
        self.first_generation = self.first_generation & ~done
        self._begin_wait(done)
        if self.t % self.cfg.refresh_every == 0:
            self._refresh()
        info["held_back"] = self.throw_holds > 0  # waiting for a first throw after the next refresh (reset(stagger))
        info["curriculum"] = self.curriculum()
        obs = self._observe()
        return obs, reward, done, info

    def _update_curriculum(self, ended: torch.Tensor, success: torch.Tensor, obj: torch.Tensor, mode: torch.Tensor):
        """Running success rates of finished episodes, per throw mode; stages advance as thresholds are crossed.
        Kept as device tensors between refreshes and folded into floats there (no sync per step)."""
        overhand = mode > 0.5
        unlocked = obj < torch.where(overhand, self.mode_objects_unlocked[1], self.mode_objects_unlocked[0])
        # a catch counts only with its episode: the first generation's (left out of `ended`) would otherwise come in
        # alone, and their synchronised burst after a resume drove the success EMA to 1.44 (GPU, update 1794)
        counted = ended & unlocked
        caught = success & counted
        self._cur_n += torch.stack([(counted & ~overhand).sum(), (counted & overhand).sum()])
        self._cur_s += torch.stack([(caught & ~overhand).sum(), (caught & overhand).sum()])

    def _fold_curriculum(self):
        counts = torch.cat([self._cur_n, self._cur_s])
        if self._curriculum_is_global():
            # torchrun: every rank's env advances on the success rate of all ranks' episodes, in lockstep
            torch.distributed.all_reduce(counts)
        n0, n1, s0, s1 = counts.tolist()  # the refresh's one host sync
        self._cur_n.zero_()
        self._cur_s.zero_()
        self.total_episodes += int(n0 + n1)
        # one track per mode, or both modes as one track whose outcome is copied to both
        tracks = [(0,), (1,)] if self.cfg.curriculum_per_mode else [(0, 1)]
        for track in tracks:
            n = int(sum((n0, n1)[i] for i in track))
            s = float(sum((s0, s1)[i] for i in track))
            if n:
                new = self._advance(track[0], n, s / n)
                for i in track:
                    self.mode_throw_stage[i], self.mode_objects_unlocked[i], self.mode_success_ema[i], \
                        self.mode_stage_episodes[i] = new

    def _advance(self, i: int, n: int, rate: float) -> tuple[float, int, float, int]:
        """Mode i's curriculum after n more episodes at success rate `rate`: (stage, objects, success EMA, episodes
        at this stage). Objects are unlocked first, then the throw range widens."""
        cfg = self.cfg
        stage, objects, ema, episodes = (self.mode_throw_stage[i], self.mode_objects_unlocked[i],
                                         self.mode_success_ema[i], self.mode_stage_episodes[i])
        w = 1.0 - (1.0 - cfg.curriculum_ema) ** max(1, n / 64)
        ema = (1 - w) * ema + w * rate
        episodes += n
        overhand_gate = cfg.overhand_success_threshold if i == 1 and cfg.curriculum_per_mode else None
        object_gate = cfg.object_success_threshold if overhand_gate is None else overhand_gate
        throw_gate = cfg.throw_success_threshold if overhand_gate is None else overhand_gate
        if episodes < cfg.curriculum_min_episodes:
            pass
        elif cfg.object_curriculum and objects < len(self.objects) and ema > object_gate:
            objects, episodes, ema = objects + 1, 0, ema * 0.8
        elif cfg.throw_curriculum and stage < 1.0 and ema > throw_gate:
            stage, episodes, ema = min(1.0, stage + cfg.throw_stage_step), 0, ema * 0.8
        return stage, objects, ema, episodes

    def _curriculum_is_global(self) -> bool:
        """Under torch.distributed, a training env (curricula on, no replayed tosses) shares its episode counts with
        the other ranks' training envs; every rank must then step its env the same number of times (they do)."""
        cfg = self.cfg
        return (torch.distributed.is_available() and torch.distributed.is_initialized()
                and torch.distributed.get_world_size() > 1 and self.toss_list is None
                and (cfg.throw_curriculum or cfg.object_curriculum))

    def _begin_wait(self, worlds: torch.Tensor):
        """Worlds that ended: park the object far above, return the robot to its start pose, plan the
        next toss; the throw starts at the next refresh."""
        cfg, N, dev = self.cfg, self.num_envs, self.device
        w = worlds.unsqueeze(-1)
        for k in self.episode_sums:
            self.episode_sums[k] = torch.where(worlds, torch.zeros_like(self.episode_sums[k]), self.episode_sums[k])
        self.episode_step = torch.where(worlds, torch.zeros_like(self.episode_step), self.episode_step)
        self.held_steps = torch.where(worlds, torch.zeros_like(self.held_steps), self.held_steps)
        self.prev_action = torch.where(w, torch.zeros_like(self.prev_action), self.prev_action)
        self.waiting = self.waiting | worlds

        # next toss: object (curriculum), scale, mode, latencies, throw
        launch = self.tosses_planned + torch.cumsum(worlds.long(), 0) - 1  # in launch order, over all worlds
        self.toss_index = torch.where(worlds, launch, self.toss_index)
        rows = self.toss_rows
        row = self.toss_index % cfg.toss_table if rows is not None else None
        if rows is not None:  # cfg.toss_table: the n-th launch's throw, drawn up front
            obj, scale_idx, mode = rows["object"][row], rows["scale_idx"][row], rows["mode"][row]
            start, vel, spin, target = (rows[k][row] for k in ("start", "velocity", "spin", "target"))
        elif self.toss_list is None:
            (k_under, k_over), (s_under, s_over) = self.mode_objects_unlocked, self.mode_throw_stage
            cycle = cfg.object_order == "cycle"
            if k_under == k_over and not cycle:
                obj = torch.randint(0, k_under, (N,), device=dev, generator=self.gen)
            elif not cycle:  # drawn after the mode, from that mode's unlocked objects
                obj_u = torch.rand(N, device=dev, generator=self.gen)
            scale_idx = torch.randint(0, self.num_scales, (N,), device=dev, generator=self.gen)
            mode = (torch.rand(N, device=dev, generator=self.gen) < cfg.overhand_share).float()
            unlocked = torch.where(mode > 0.5, k_over, k_under)
            if cycle:  # in launch order, over all worlds: the n-th toss begun throws object n mod unlocked
                obj = launch % unlocked
            elif k_under != k_over:
                obj = (obj_u * unlocked).long()
            stage = s_under if s_under == s_over else torch.where(mode > 0.5, s_over, s_under)
            start, vel, spin, target = self._sample_tosses(N, stage)
        else:
            tl = self.toss_list
            obj, scale_idx, mode = tl["object"][:N].to(dev), tl["scale_idx"][:N].to(dev), tl["mode"][:N].to(dev)
            start, vel, spin, target = (tl[k][:N].to(dev) for k in ("start", "velocity", "spin", "target"))
        self.tosses_planned = self.tosses_planned + worlds.long().sum()
        variant = obj * self.num_scales + scale_idx
        self.variant_request = torch.where(worlds, variant.int(), self.variant_request)
        self.mode = torch.where(worlds, mode, self.mode)
        self.toss_start = torch.where(w, start, self.toss_start)
        self.toss_vel = torch.where(w, vel, self.toss_vel)
        self.toss_spin = torch.where(w, spin, self.toss_spin)
        self.toss_target = torch.where(w, target, self.toss_target)
        if rows is not None:
            self.obs_latency = torch.where(worlds, rows["obs_latency"][row], self.obs_latency)
            self.act_latency = torch.where(worlds, rows["act_latency"][row], self.act_latency)
        else:
            lo, hi = cfg.obs_latency_steps
            self.obs_latency = torch.where(worlds, torch.randint(lo, hi + 1, (N,), device=dev, generator=self.gen), self.obs_latency)
            lo, hi = cfg.action_latency_steps
            self.act_latency = torch.where(worlds, torch.randint(lo, hi + 1, (N,), device=dev, generator=self.gen), self.act_latency)

        # robot back to its start pose (with start-pose noise), object parked 50 m up, at rest
        home = torch.where(self.mode.unsqueeze(-1) > 0.5, self.arm_home_overhand, self.arm_home_underhand)
        noise_scale = 0.0 if self.toss_list is not None else cfg.noise_start_pose
        robot_q = torch.cat([home, torch.zeros(N, 16, device=dev)], 1)
        start_noise = rows["start_noise"][row] if rows is not None else noise_scale * torch.randn(N, 22, device=dev, generator=self.gen)
        robot_q = (robot_q + start_noise).clamp(self.joint_lower, self.joint_upper)
        parked = self.parked_pose
        self.q[:, :22] = torch.where(w, robot_q, self.q[:, :22])
        self.q[:, 22:29] = torch.where(w, parked, self.q[:, 22:29])
        self.qd[:] = torch.where(w, torch.zeros_like(self.qd), self.qd)
        self.target[:, :22] = torch.where(w, robot_q, self.target[:, :22])
        self._reset_solver(worlds)

    def _reset_solver(self, worlds: torch.Tensor):
        mask = torch.cat([worlds, torch.zeros(1, dtype=torch.bool, device=self.device)])
        ph = self.physics
        ph.solver.reset(ph.state_0, world_mask=wp.from_torch(mask, dtype=wp.bool), flags=0)
        newton.eval_fk(self.scene.model, ph.state_0.joint_q, ph.state_0.joint_qd, ph.state_0)

    def _draw_toss_table(self, rows: int) -> dict[str, torch.Tensor]:
        """cfg.toss_table: `rows` throws in launch order with each episode's randomised parameters, drawn as
        _begin_wait and _refresh draw them for a world (same distributions) from a stream of their own, seeded by
        cfg.seed, so that the n-th launch meets row n whatever happened before it."""
        cfg, dev = self.cfg, self.device
        g = torch.Generator(device=dev)
        g.manual_seed(cfg.seed + 7919)
        u = lambda *shape: torch.rand(*shape, device=dev, generator=g)  # noqa: E731
        span = lambda r, *shape: r[0] + (r[1] - r[0]) * u(*shape)  # noqa: E731
        (k_under, k_over), (s_under, s_over) = self.mode_objects_unlocked, self.mode_throw_stage
        mode = (u(rows) < cfg.overhand_share).float()
        unlocked = torch.where(mode > 0.5, k_over, k_under)
        if cfg.object_order == "cycle":  # the n-th toss throws object n mod unlocked, as without the table
            obj = torch.arange(rows, device=dev) % unlocked
        else:
            obj = (u(rows) * unlocked).long()
        stage = torch.where(mode > 0.5, s_over, s_under)
        gravity = self.nominal_gravity + cfg.gravity_noise * torch.randn(rows, 3, device=dev, generator=g)
        start, vel, spin, target = self._sample_tosses(rows, stage, gen=g, gravity=self.nominal_gravity.expand(rows, 3))
        (o_lo, o_hi), (a_lo, a_hi) = cfg.obs_latency_steps, cfg.action_latency_steps
        return {"object": obj, "scale_idx": torch.randint(0, self.num_scales, (rows,), device=dev, generator=g),
                "mode": mode, "start": start, "velocity": vel, "spin": spin, "target": target,
                "obs_latency": torch.randint(o_lo, o_hi + 1, (rows,), device=dev, generator=g),
                "act_latency": torch.randint(a_lo, a_hi + 1, (rows,), device=dev, generator=g),
                "start_noise": cfg.noise_start_pose * torch.randn(rows, 22, device=dev, generator=g),
                "mass_scale": span(cfg.object_mass_range, rows), "friction": span(cfg.object_friction_range, rows),
                "robot_mass_scale": span(cfg.robot_mass_range, rows), "pd_gains": span(cfg.pd_gain_range, rows, 1),
                "gravity": gravity}

    def _sample_tosses(self, n: int, stage: float | torch.Tensor | None = None, candidates: int = 24,
                       gen: torch.Generator | None = None, gravity: torch.Tensor | None = None):
        """Ballistic throws through targets in the reach box, ranges widened by the throw curriculum stage (one
        number, or one per world; None: self.throw_stage). Each world draws `candidates` flight times and keeps the
        first feasible one (speed and launch angle in range); a world with none keeps a gentle lob straight into
        its target. gen, gravity (n, 3): the stream and gravity to draw under (the env's own, the worlds' own)."""
        cfg, dev, g = self.cfg, self.device, self.gen if gen is None else gen
        s = self.throw_stage if stage is None else stage
        u = lambda *shape: torch.rand(*shape, device=dev, generator=g)  # noqa: E731

        def span(r, easy_frac):  # curriculum: the range opens from its easy end (a share of it) to all of it
            lo, hi = r
            return lo, lo + (hi - lo) * (easy_frac + (1 - easy_frac) * s)

        def centred(r, easy_frac):  # curriculum: the range opens from its middle
            lo, hi = r
            mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * (easy_frac + (1 - easy_frac) * s)
            return mid - half, mid + half

        tx, ty, tz = centred(cfg.target_x, 0.3), centred(cfg.target_y, 0.2), centred(cfg.target_z, 0.3)
        target = torch.stack([tx[0] + (tx[1] - tx[0]) * u(n), ty[0] + (ty[1] - ty[0]) * u(n), tz[0] + (tz[1] - tz[0]) * u(n)], -1)
        d_lo, d_hi = span(cfg.start_distance, 0.2)
        dist = d_lo + (d_hi - d_lo) * u(n)
        az = math.radians(cfg.start_azimuth_deg) * (2 * u(n) - 1) * (0.3 + 0.7 * s)
        h_lo, h_hi = centred(cfg.start_height, 0.3)
        start = torch.stack([dist * torch.cos(az), dist * torch.sin(az), h_lo + (h_hi - h_lo) * u(n)], -1)
        v_lo, v_hi = cfg.speed[0], span(cfg.speed, 0.3)[1]
        gravity = self.gravity[:n] if gravity is None else gravity
        flight = 0.1 + 1.4 * u(n, candidates)  # s
        vel = solve_launch_velocity(start.unsqueeze(1), target.unsqueeze(1), gravity.unsqueeze(1), flight)
        speed = vel.norm(dim=-1)
        horiz = (vel[..., :2] * (target - start)[:, None, :2]).sum(-1) / (target - start)[:, None, :2].norm(dim=-1).clamp_min(1e-6)
        angle = torch.rad2deg(torch.atan2(vel[..., 2], horiz))
        apex = start[:, None, 2] + vel[..., 2].clamp_min(0) ** 2 / (2 * gravity[:, None, 2].abs())
        v_hi = v_hi.unsqueeze(-1) if torch.is_tensor(v_hi) else v_hi  # per world: against each candidate
        ok = (speed >= v_lo) & (speed <= v_hi) & (angle >= cfg.launch_angle_deg[0]) & (angle <= cfg.launch_angle_deg[1])
        ok &= apex <= cfg.max_apex
        first = torch.where(ok.any(1), ok.float().argmax(1), torch.zeros(n, dtype=torch.long, device=dev))
        chosen = vel[torch.arange(n, device=dev), first]
        # fallback: a lob from 0.6 m in front of the target, 0.5 m above it, 0.6 s flight
        fb_start = target + torch.tensor([0.6, 0.0, 0.5], device=dev)
        fb_vel = solve_launch_velocity(fb_start, target, gravity, torch.full((n,), 0.6, device=dev))
        feasible = ok.any(1).unsqueeze(-1)
        start = torch.where(feasible, start, fb_start)
        chosen = torch.where(feasible, chosen, fb_vel)
        axis = torch.nn.functional.normalize(torch.randn(n, 3, device=dev, generator=g), dim=-1)
        rate = torch.deg2rad(cfg.spin_deg_s[0] + (cfg.spin_deg_s[1] - cfg.spin_deg_s[0]) * u(n))
        return start, chosen, axis * rate.unsqueeze(-1), target

    def _refresh(self, force: bool = False):
        """Give every waiting world whose throw is not held back (reset(stagger)) its object and randomised
        parameters, then launch its throw."""
        self._fold_curriculum()
        w = self.waiting & (self.throw_holds == 0)
        self.throw_holds = (self.throw_holds - self.waiting.long()).clamp_min(0)
        if not force and not bool(w.any().item()):
            return
        cfg, N, dev, g = self.cfg, self.num_envs, self.device, self.gen
        u = lambda *shape: torch.rand(*shape, device=dev, generator=g)  # noqa: E731
        sel = torch.where(w, self.variant_request, torch.full_like(self.variant_request, -1))
        model = self.scene.model
        flags = model.select_body_variants(wp.from_torch(sel, dtype=wp.int32), bodies=self.object_body_index)
        self.variant = torch.where(w, self.variant_request.long(), self.variant)
        # object mass and friction, robot masses, PD gains, gravity
        ob = self.scene.body["object"]
        replay = self.toss_list is not None  # replayed tosses run on the nominal parameters
        span = lambda r, *shape: torch.ones(*shape, device=dev) if replay else r[0] + (r[1] - r[0]) * u(*shape)  # noqa: E731
        table = self.toss_rows  # cfg.toss_table: each world's row holds its episode's parameters
        trow = self.toss_index % cfg.toss_table if table is not None else None
        draw = lambda key, r, *shape: table[key][trow] if table is not None else span(r, *shape)  # noqa: E731
        mscale = draw("mass_scale", cfg.object_mass_range, N)
        mass = (self.variant_mass[self.variant] * mscale).clamp(max=cfg.object_mass_max)
        ratio = mass / self.body_mass_view[:, ob].clamp_min(1e-9)
        self.body_mass_view[:, ob] = torch.where(w, mass, self.body_mass_view[:, ob])
        self.body_inv_mass_view[:, ob] = torch.where(w, 1.0 / mass, self.body_inv_mass_view[:, ob])
        inertia = self.body_inertia_view[:, ob] * ratio.view(N, 1, 1)
        self.body_inertia_view[:, ob] = torch.where(w.view(N, 1, 1), inertia, self.body_inertia_view[:, ob])
        self.body_inv_inertia_view[:, ob] = torch.where(w.view(N, 1, 1), torch.linalg.inv(self.body_inertia_view[:, ob]), self.body_inv_inertia_view[:, ob])
        self.obj_mass = torch.where(w, mass, self.obj_mass)
        mu = torch.full((N,), scene.OBJECT_MU, device=dev) if replay else draw("friction", cfg.object_friction_range, N)
        self.obj_mu = torch.where(w, mu, self.obj_mu)
        rows = self.obj_shape_rows
        self.shape_mu_view[rows.flatten()] = torch.where(w.unsqueeze(-1), mu.unsqueeze(-1).expand_as(rows), self.shape_mu_view[rows]).flatten()
        rm = draw("robot_mass_scale", cfg.robot_mass_range, N)
        self.robot_mass_scale = torch.where(w, rm, self.robot_mass_scale)
        nr = self.nominal_robot_mass.shape[1]
        self.body_mass_view[:, :nr] = torch.where(w.unsqueeze(-1), self.nominal_robot_mass * rm.unsqueeze(-1), self.body_mass_view[:, :nr])
        self.body_inv_mass_view[:, :nr] = 1.0 / self.body_mass_view[:, :nr].clamp_min(1e-9)
        ri = self.nominal_robot_inertia * rm.view(N, 1, 1, 1)
        wi = w.view(N, 1, 1, 1)
        self.body_inertia_view[:, :nr] = torch.where(wi, ri, self.body_inertia_view[:, :nr])
        self.body_inv_inertia_view[:, :nr] = torch.where(wi, torch.linalg.inv(ri), self.body_inv_inertia_view[:, :nr])
        gains = draw("pd_gains", cfg.pd_gain_range, N, 1)
        self.ke_view[:] = torch.where(w.unsqueeze(-1), self.nominal_ke * gains, self.ke_view)
        self.kd_view[:] = torch.where(w.unsqueeze(-1), self.nominal_kd * gains, self.kd_view)
        if replay:  # replayed tosses fly under nominal gravity, as they were drawn
            self.gravity = torch.where(w.unsqueeze(-1), self.nominal_gravity, self.gravity)
        else:
            grav = (table["gravity"][trow] if table is not None
                    else self.nominal_gravity + cfg.gravity_noise * torch.randn(N, 3, device=dev, generator=g))
            self.gravity = torch.where(w.unsqueeze(-1), grav, self.gravity)
            # the toss was planned under the old gravity: re-solve its velocity under the new one
            flight = self._flight_time(self.toss_start, self.toss_vel, self.toss_target)
            self.toss_vel = torch.where(w.unsqueeze(-1), solve_launch_velocity(self.toss_start, self.toss_target, self.gravity, flight), self.toss_vel)
        self.gravity_view[:N] = self.gravity
        flags |= int(newton.ModelFlags.BODY_INERTIAL_PROPERTIES | newton.ModelFlags.SHAPE_PROPERTIES
                     | newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES | newton.ModelFlags.MODEL_PROPERTIES)
        self._notify_solver(flags)
        # launch: object at its start pose with its throw velocity and spin
        self.q[:, 22:25] = torch.where(w.unsqueeze(-1), self.toss_start, self.q[:, 22:25])
        self.q[:, 25:29] = torch.where(w.unsqueeze(-1), self.parked_pose[:, 3:], self.q[:, 25:29])
        # the solver's semi-implicit Euler steps drift by g dt t / 2 from the true parabola: starting
        # half a step's gravity "late" cancels it, so the simulated path passes through the target
        launch_vel = self.toss_vel - 0.5 * self.gravity * self.cfg.physics_dt
        self.qd[:, 22:25] = torch.where(w.unsqueeze(-1), launch_vel, self.qd[:, 22:25])
        self.qd[:, 25:28] = torch.where(w.unsqueeze(-1), self.toss_spin, self.qd[:, 25:28])
        self.episode_step = torch.where(w, torch.zeros_like(self.episode_step), self.episode_step)
        self.waiting = self.waiting & ~w
        newton.eval_fk(model, self.physics.state_0.joint_q, self.physics.state_0.joint_qd, self.physics.state_0)

    def _notify_solver(self, flags: int):
        """The solver's model-change notification: eager, or (cfg.capture_refresh) replayed from a graph captured at
        the first refresh. It costs ~32 ms at any world count on an H100 eagerly, which is launch and host work."""
        solver = self.physics.solver
        if not self.cfg.capture_refresh:
            solver.notify_model_changed(flags)
            return
        if self._notify_graph is None or self._notify_flags != flags:
            solver.notify_model_changed(flags)  # does this refresh's work and compiles every kernel before capture
            with wp.ScopedCapture(device=self.wp_device) as capture:
                solver.notify_model_changed(flags)
            self._notify_graph, self._notify_flags = capture.graph, flags
        else:
            wp.capture_launch(self._notify_graph)

    @staticmethod
    def _flight_time(start, vel, target):
        horiz = (target - start)[:, :2].norm(dim=-1)
        vh = vel[:, :2].norm(dim=-1).clamp_min(1e-6)
        return (horiz / vh).clamp(0.05, 3.0)

    def _observe(self, fill_history: bool = False) -> dict:
        cfg, N, dev, g = self.cfg, self.num_envs, self.device, self.gen
        palm_pos, palm_normal, tip_pos, obj_pos, obj_quat, palm = self.frames()
        thrown = (~self.waiting).float().unsqueeze(-1)
        # while waiting, the object is represented by its planned start pose at rest
        obj_pos_obs = torch.where(self.waiting.unsqueeze(-1), self.toss_start, obj_pos)
        obj_vel = torch.where(self.waiting.unsqueeze(-1), torch.zeros_like(obj_pos), self.qd[:, 22:25])
        obj_angvel = torch.where(self.waiting.unsqueeze(-1), torch.zeros_like(obj_pos), self.qd[:, 25:28])
        q, qd = self.q[:, :22], self.qd[:, :22]
        obj_bbox = self.variant_bbox[self.variant]

        def proprio(q, qd, palm_pos, palm_quat):
            return torch.cat([q, qd * 0.1, self.prev_action, palm_pos, palm_quat, self.mode.unsqueeze(-1)], -1)

        def privileged(obj_pos, obj_quat, obj_vel, obj_angvel, palm_pos):
            tip_dist = (tip_pos - obj_pos.unsqueeze(1)).norm(dim=-1)
            return torch.cat([
                obj_pos, obj_quat, obj_vel * 0.2, obj_angvel * 0.1, obj_pos - palm_pos, tip_dist,
                self.gravity * 0.1, self.obs_latency.float().unsqueeze(-1) * self.control_dt * 5,
                self.variant_scale[self.variant].unsqueeze(-1), self.obj_mu.unsqueeze(-1), self.obj_mass.unsqueeze(-1) * 5,
                self.robot_mass_scale.unsqueeze(-1), obj_bbox * 10, thrown,
                (self.episode_step.float() / self.max_episode_steps).unsqueeze(-1),
            ], -1)

        true_proprio = proprio(q, qd, palm_pos, palm[:, 3:])
        critic = torch.cat([true_proprio, privileged(obj_pos_obs, obj_quat, obj_vel, obj_angvel, palm_pos)], -1)
        # noisy, then delayed, copies for the policy
        rn = lambda *s: torch.randn(*s, device=dev, generator=g)  # noqa: E731
        rot_noise = quat_from_axis_angle(torch.nn.functional.normalize(rn(N, 3), dim=-1), cfg.noise_obj_rot * rn(N).abs())
        noisy_proprio = proprio(q + cfg.noise_joint_pos * rn(N, 22), qd + cfg.noise_joint_vel * rn(N, 22),
                                palm_pos + cfg.noise_ee_pos * rn(N, 3), palm[:, 3:])
        noisy_priv = privileged(obj_pos_obs + cfg.noise_obj_pos * rn(N, 3), quat_mul(rot_noise, obj_quat),
                                obj_vel + cfg.noise_obj_vel * rn(N, 3), obj_angvel + cfg.noise_obj_angvel * rn(N, 3), palm_pos)
        slot = self.t % self.hist_len
        policy_now = torch.cat([noisy_proprio, noisy_priv], -1)
        if fill_history:
            self.obs_hist["policy"][:] = policy_now
            self.obs_hist["proprio"][:] = noisy_proprio
        self.obs_hist["policy"][slot] = policy_now
        self.obs_hist["proprio"][slot] = noisy_proprio
        idx = (self.t - self.obs_latency) % self.hist_len
        obs = {
            "policy": self.obs_hist["policy"][idx, self.arange],
            "proprio": self.obs_hist["proprio"][idx, self.arange],
            "critic": critic,
        }
        object_now = None
        if cfg.depth:
            depth = self.render_depth()
            depth = depth + cfg.depth_noise * rn(*depth.shape)
            holes = torch.rand(depth.shape, device=dev, generator=g) < cfg.depth_dropout
            depth = torch.where(holes, torch.full_like(depth, cfg.depth_far), depth).clamp(cfg.depth_near, cfg.depth_far)
            if cfg.proprio_object.startswith("detect"):
                object_now = self.detect_object(depth, holes)
                if cfg.proprio_object == "detect_vel":
                    # a world reset this step may be thrown already (a refresh in the same step): episode_step 0
                    tracking = thrown * (self.episode_step > 0).float().unsqueeze(-1)
                    object_now = torch.cat([object_now, self.track_object(object_now, tracking)], -1)
            k = cfg.detect_supersample
            if k > 1:  # the centre pixel of each k x k block: the image a render at the image's size gives
                depth = depth[:, k // 2::k, k // 2::k]
            if fill_history:
                self.depth_hist[:] = depth.half()
            self.depth_hist[slot] = depth.half()
            obs["depth"] = self.depth_hist[idx, self.arange].float().unsqueeze(1)  # (N, 1, H, W) m
        if cfg.proprio_object.startswith("oracle"):
            object_now = torch.cat([self.obs_field(policy_now, "obj_pos"), thrown], -1)
            if cfg.proprio_object == "oracle_vel":
                object_now = torch.cat([object_now, self.obs_field(policy_now, "obj_vel") * thrown, thrown], -1)
        if object_now is not None:
            hist = self.obs_hist["proprio_object"]
            if fill_history:
                hist[:] = object_now
            hist[slot] = object_now
            obs["proprio"] = torch.cat([obs["proprio"], hist[idx, self.arange]], -1)
        return obs

    def obs_field(self, obs_vec: torch.Tensor, name: str) -> torch.Tensor:
        """One quantity of obs["policy"] or obs["critic"] (N, D) in its own unit (see self.obs_fields): (N, size)."""
        lo, hi, factor = self.obs_fields[name]
        return obs_vec[:, lo:hi] / factor

    def _join(self):
        if self.stream is not None:
            torch.cuda.current_stream(self.device).wait_stream(self.stream)


# MuJoCo-Warp capacity bits (nefc/njmax, nconmax, broadphase) and Newton's contact-pipeline bits;
# the line-search iteration warning is a quality, not a capacity, flag and is left out
_CAPACITY_BITS = int(newton.solvers.SolverMuJoCo.OverflowBits.CONTACT_PIPELINE | newton.solvers.SolverMuJoCo.OverflowBits.SOLVER_NCONMAX) | 0x3
# the Newton solver ran out of iterations (a quality flag, like the line search's)
_ITERATIONS_BIT = int(mujoco_warp.OverflowType.ITERATIONS)


class _NullCtx:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class _StreamCtx:
    """Runs torch and Warp work of the env on one CUDA stream, so that Warp can capture graphs."""

    def __init__(self, stream):
        self.stream = stream

    def __enter__(self):
        self.torch_ctx = torch.cuda.stream(self.stream)
        self.torch_ctx.__enter__()
        self.wp_ctx = wp.ScopedStream(wp.stream_from_torch(self.stream))
        self.wp_ctx.__enter__()
        return self

    def __exit__(self, *exc):
        self.wp_ctx.__exit__(*exc)
        self.torch_ctx.__exit__(*exc)
        return False


# ----------------------------------------------------------------------------------------------
# benchmark tosses
# ----------------------------------------------------------------------------------------------
BENCHMARK_TOSSES = os.path.join(ROOT, "assets", "benchmark_tosses.json")


def load_tosses(path: str, object_names: list[str], scales) -> dict:
    """Read a toss list (JSON) into tensors; objects by name, scales snapped to the env's bins."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"toss file not found: {path}")
    with open(path) as f:
        tosses = json.load(f)["tosses"]
    out = {k: [] for k in ("object", "scale_idx", "mode", "start", "velocity", "spin", "target")}
    for i, t in enumerate(tosses):
        if t["object"] not in object_names:
            raise ValueError(f"{path}: toss {i} names object {t['object']!r}, not in this env's objects {object_names}")
        out["object"].append(object_names.index(t["object"]))
        out["scale_idx"].append(int(np.argmin([abs(s - t["scale"]) for s in scales])))
        out["mode"].append(1.0 if t["mode"] == "overhand" else 0.0)
        for k in ("start", "velocity", "spin", "target"):
            out[k].append(t[k])
    return {k: torch.tensor(v) for k, v in out.items()}


def make_benchmark_tosses(path: str = BENCHMARK_TOSSES, count: int = 25, seed: int = 2024) -> None:
    """Draw the fixed benchmark tosses once (full throw ranges, training objects) and write them."""
    cfg = CatchEnvCfg(throw_stage_start=1.0, throw_curriculum=False, object_curriculum=False, seed=seed)
    objects, _ = scene.load_objects(cfg.manifest, "train")
    # the sampler only needs the throw-range part of the env: run it on a bare instance
    env = CatchEnv.__new__(CatchEnv)
    env.cfg, env.device = cfg, torch.device("cpu")
    env.gen = torch.Generator().manual_seed(seed)
    env.throw_stage = 1.0
    env.gravity = torch.tensor([0.0, 0.0, -9.81]).repeat(count, 1)
    start, vel, spin, target = env._sample_tosses(count)
    obj = torch.randint(0, len(objects), (count,), generator=env.gen)
    scale = torch.tensor(cfg.object_scales)[torch.randint(0, len(cfg.object_scales), (count,), generator=env.gen)]
    mode = torch.rand(count, generator=env.gen) < cfg.overhand_share
    r = lambda v: [round(float(x), 5) for x in v]  # noqa: E731
    tosses = [{"object": objects[int(obj[i])]["name"], "scale": round(float(scale[i]), 3),
               "mode": "overhand" if mode[i] else "underhand", "start": r(start[i]), "velocity": r(vel[i]),
               "spin": r(spin[i]), "target": r(target[i]), "speed": round(float(vel[i].norm()), 3)} for i in range(count)]
    with open(path, "w") as f:
        json.dump({"seed": seed, "note": "drawn once by env.make_benchmark_tosses(); replayed world by world",
                   "tosses": tosses}, f, indent=1)


# ----------------------------------------------------------------------------------------------
# benchmark
# ----------------------------------------------------------------------------------------------
def benchmark(num_envs: int, device: str, steps: int = 200, cfg: CatchEnvCfg | None = None,
              policy_path: str | None = None, kernel_steps: int = 0) -> dict:
    """env-steps/s of CatchEnv.step with uniformly random actions, contacts on. policy_path: a teacher checkpoint
    acts instead (its deterministic actions, inference included in the time): a policy that catches keeps objects
    in the hand, and in-hand contacts cost the solver more than random flailing does. kernel_steps > 0 (CUDA): after
    the timed run, that many more steps with the physics launched kernel by kernel (not as a graph) under Warp's
    activity timing; "top_kernels" lists the Warp kernels with the most GPU time, in ms per control step."""
    import gc
    gc.collect()  # the previous size's env (reference cycles) must not count in this one's memory
    if torch.cuda.is_available():
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()
    policy = None
    if policy_path:
        from evaluate import TRAINED_PHYSICS_FIELDS, load_teacher  # lazy: evaluate imports this module
        policy = load_teacher(policy_path, device)
        # the start poses and action space it was trained with (a palm-down teacher acts palm-down); the physics step
        # is the bench's own (its flags say what is timed), not the one the teacher learned at
        trained = {k: v for k, v in policy.env_overrides().items() if k not in TRAINED_PHYSICS_FIELDS}
        cfg = dataclasses.replace(cfg or CatchEnvCfg(), **trained)
    t0 = time.perf_counter()
    env = CatchEnv(num_envs, device, cfg)
    obs = env.reset()
    build_s = time.perf_counter() - t0
    gen = torch.Generator(device=env.device).manual_seed(0)
    if policy is not None:
        policy.check_env(env)
    else:
        policy = lambda obs, env, starts: torch.rand(num_envs, env.num_actions, device=env.device,  # noqa: E731
                                                     generator=gen) * 2 - 1
    starts = torch.ones(num_envs, dtype=torch.bool, device=env.device)
    # warm-up: with a policy, long enough for the first throws to arrive and be caught
    warmup = 20 if not policy_path else env.max_episode_steps // 2
    for _ in range(warmup):
        obs, _, starts, _ = env.step(policy(obs, env, starts))
    if env.device.type == "cuda":
        torch.cuda.synchronize()
    # the physics graph timed inside the run too (CUDA events on the env's stream: no sync per step), since the
    # physics of settled worlds, timed apart after the run, reads as little as half of it under a catching policy
    physics_spans, untimed_physics_step = [], env.physics.step

    def timed_physics_step():
        if env.device.type == "cuda":
            span = (torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True))
            span[0].record()
            untimed_physics_step()
            span[1].record()
            physics_spans.append(span)
        else:  # Warp's CPU launches return when done
            t = time.perf_counter()
            untimed_physics_step()
            physics_spans.append(1000 * (time.perf_counter() - t))

    env.physics.step = timed_physics_step
    t0 = time.perf_counter()
    done_acc = torch.zeros((), device=env.device)
    blowups_acc = torch.zeros(len(BLOWUP_CAUSES), dtype=torch.long, device=env.device)
    for _ in range(steps):
        obs, _, done, info = env.step(policy(obs, env, starts))
        starts = done
        done_acc += done.sum()
        blowups_acc += info["blowup_causes"]
    if env.device.type == "cuda":
        torch.cuda.synchronize()
    elapsed = time.perf_counter() - t0
    env.physics.step = untimed_physics_step
    physics_in_run_ms = (sum(a.elapsed_time(b) for a, b in physics_spans) if env.device.type == "cuda"
                         else sum(physics_spans)) / steps
    # where the step's time goes: the graph-captured physics alone, and one object refresh (paid every refresh_every
    # steps by the worlds' batched resets); the rest of ms_per_step is actions, observations, rewards and resets.
    # other_ms assumes a refresh every refresh_every steps, as at thousands of worlds, where some world always waits;
    # with a few worlds refreshes are skipped and it reads low (even negative)
    sync = torch.cuda.synchronize if env.device.type == "cuda" else (lambda: None)
    with env._on_stream():
        t_p = time.perf_counter()
        for _ in range(20):
            env.physics.step()
        sync()
        physics_ms = 1000 * (time.perf_counter() - t_p) / 20
        collide_ms = 1000 * env.physics.time_collision(20) / 20  # of physics_ms; the rest is the solver and sensor
        t_r = time.perf_counter()
        for _ in range(3):
            env._refresh(force=True)  # no world waits: the cost of the solver notification and forward kinematics
        sync()
        refresh_ms = 1000 * (time.perf_counter() - t_r) / 3
    env._join()
    # physics_ms: after the run, apart; physics_in_run_ms: the same graph during the timed steps (other_ms uses it;
    # before 2026-12-14 other_ms used physics_ms)
    profile = {"physics_ms": round(physics_ms, 2), "physics_in_run_ms": round(physics_in_run_ms, 2),
               "collide_ms": round(collide_ms, 2), "refresh_ms": round(refresh_ms, 2),
               "other_ms": round(1000 * elapsed / steps - physics_in_run_ms - refresh_ms / env.cfg.refresh_every, 2)}
    render = {}
    if env.cfg.depth:  # the camera alone: one batched ray-traced depth image per world per call
        renders = max(5, steps // 4)
        t_r = time.perf_counter()
        for _ in range(renders):
            env.render_depth()
        sync()
        render_s = time.perf_counter() - t_r
        render = {"depth_frames_per_s": round(renders * num_envs / render_s), "ms_per_render": round(1000 * render_s / renders, 2)}
    kernels = {"top_kernels": profile_kernels(env, policy, obs, starts, kernel_steps)} \
        if kernel_steps > 0 and env.device.type == "cuda" else {}
    mem = torch.cuda.max_memory_allocated() / 2**30 if env.device.type == "cuda" else float("nan")
    free, total = torch.cuda.mem_get_info() if env.device.type == "cuda" else (0, 0)
    return {"worlds": num_envs, "env_steps_per_s": round(steps * num_envs / elapsed), "ms_per_step": round(1000 * elapsed / steps, 2),
            "build_s": round(build_s, 1), "gpu_mem_used_gb": round((total - free) / 2**30, 2), "torch_peak_gb": round(mem, 2),
            "episodes_ended": int(done_acc.item()), "control_dt": env.control_dt, "substeps": env.cfg.substeps,
            # worlds reset as blown up during the timed steps, by cause (one world may count under several)
            "blowup_causes": dict(zip(BLOWUP_CAUSES, blowups_acc.tolist())),
            # at the end of the run: the collision pipeline's contacts, speculative ones included
            "contacts_per_world": round(int(env.physics.contacts.rigid_contact_count.numpy()[0]) / num_envs, 2),
            **profile, **render, **kernels}


def profile_kernels(env: CatchEnv, policy, obs: dict, starts: torch.Tensor, steps: int, top: int = 20) -> dict:
    """GPU time per Warp kernel over `steps` control steps, ms per step, the `top` largest: where the physics
    spends its time. The physics runs uncaptured meanwhile, so that each launch is timed (its convergence loops
    may then run differently from the graph's: compare shares, not totals, with the captured step)."""
    graph, env.physics.graph = env.physics.graph, None
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    try:
        for _ in range(steps):
            obs, _, starts, _ = env.step(policy(obs, env, starts))
    finally:
        results = wp.timing_end()
        env.physics.graph = graph
    per_kernel: dict[str, float] = {}
    for r in results:
        per_kernel[r.name] = per_kernel.get(r.name, 0.0) + r.elapsed
    ranked = sorted(per_kernel.items(), key=lambda kv: -kv[1])
    return {"total_ms": round(sum(per_kernel.values()) / steps, 3), "launches": round(len(results) / steps),
            **{name: round(ms / steps, 3) for name, ms in ranked[:top]}}


def depth_strip(path: str, px: int = 64, frames: int = 8, toss: int = 21, device: str = "cpu") -> None:
    """PNG strip of obs["depth"] as the student receives it (noise, dropout, latency) through one benchmark
    toss, the arm holding its start pose: one frame every few control steps from the launch on."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(BENCHMARK_TOSSES) as f:
        tosses = json.load(f)["tosses"]
    tmp = path + ".toss.json"
    with open(tmp, "w") as f:
        json.dump({"tosses": tosses[toss:toss + 1]}, f)
    cfg = CatchEnvCfg(depth=True, depth_width=px, depth_height=px, toss_file=tmp, throw_curriculum=False,
                      object_curriculum=False)
    try:
        env = CatchEnv(1, device, cfg)
    finally:
        os.remove(tmp)
    obs = env.reset()
    hold = torch.zeros(1, env.num_actions, device=env.device)  # arm: no motion; hand: mid-range targets
    seen, t = [], 0
    while len(seen) < 60 and t < 400:  # the wait before the launch, then the flight, seen late by the latency
        obs, _, done, info = env.step(hold)
        t += 1
        if not bool(info["waiting"][0]):
            seen.append((t, obs["depth"][0, 0].cpu().numpy()))
        if bool(done[0]):
            break
    seen = seen[cfg.obs_latency_steps[1]:] or seen  # the first frames after the launch still show the parked scene
    picks = [seen[i] for i in np.linspace(0, len(seen) - 1, min(frames, len(seen))).round().astype(int)]
    fig, axes = plt.subplots(1, len(picks), figsize=(1.6 * len(picks), 2.0))
    for ax, (step, img) in zip(np.atleast_1d(axes), picks):
        im = ax.imshow(img, cmap="viridis_r", vmin=cfg.depth_near, vmax=cfg.depth_far)
        ax.set_title(f"t = {step * env.control_dt:.2f} s", fontsize=8)
        ax.axis("off")
    fig.colorbar(im, ax=list(np.atleast_1d(axes)), fraction=0.02, pad=0.01, label="depth (m)")
    obj = tosses[toss]["object"]
    fig.suptitle(f"obs['depth'] ({px}x{px}, noise, dropout, {cfg.obs_latency_steps[0]}-{cfg.obs_latency_steps[1]} "
                 f"steps late): benchmark toss {toss} ({obj})", fontsize=9)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="With --bench, any other flag sets a CatchEnvCfg field, as models."
                                     "config_from_args spells it: --solver-iterations 10, --capture-refresh, "
                                     "--speed 0.5 4")
    parser.add_argument("--bench", action="store_true")
    parser.add_argument("--worlds", type=int, nargs="+", default=[1024, 4096, 8192])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--depth", type=int, nargs="*", default=[],
                        help="with --bench: also time the env with the depth camera on, at these square resolutions (px)")
    parser.add_argument("--skip-plain", action="store_true", help="with --depth: time only the depth-camera runs")
    parser.add_argument("--policy", metavar="CKPT", help="with --bench: a teacher checkpoint acts instead of random "
                        "actions (realistic in-hand contact load; inference included)")
    parser.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--kernel-profile", type=int, default=0, metavar="STEPS",
                        help="with --bench on CUDA: time every Warp kernel over this many extra steps, uncaptured, and "
                             "report the largest (top_kernels, ms per step)")
    parser.add_argument("--make-benchmark-tosses", action="store_true")
    parser.add_argument("--depth-strip", metavar="PNG", help="write a strip of the student's depth images to PNG")
    args, env_flags = parser.parse_known_args()
    from models import config_from_args  # the training scripts' --env.<field> flags, without the prefix here
    base = config_from_args(CatchEnvCfg, env_flags, description="CatchEnvCfg fields (env.py --bench)")
    if args.make_benchmark_tosses:
        make_benchmark_tosses()
        print("wrote", BENCHMARK_TOSSES)
    if args.depth_strip:
        depth_strip(args.depth_strip, device=args.device)
        print("wrote", args.depth_strip)
    if args.kernel_profile and not str(args.device).startswith("cuda"):
        parser.error("--kernel-profile needs a CUDA device (Warp's activity timing)")
    if args.bench:
        defaults = CatchEnvCfg()
        changed = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)
                   if getattr(base, f.name) != getattr(defaults, f.name)}  # labels the output lines
        extra_out = {**changed, "policy": args.policy} if args.policy else changed
        for n in [] if args.skip_plain else args.worlds:
            result = benchmark(n, args.device, args.steps, base, policy_path=args.policy, kernel_steps=args.kernel_profile)
            print(json.dumps({**extra_out, **result}), flush=True)
        for px in args.depth:
            for n in args.worlds:
                cfg = dataclasses.replace(base, depth=True, depth_width=px, depth_height=px)
                result = benchmark(n, args.device, args.steps, cfg, policy_path=args.policy)
                print(json.dumps({"depth_px": px, **extra_out, **result}), flush=True)


if __name__ == "__main__":
    main()
