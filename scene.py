"""The simulated scene: an xArm6 with a LEAP hand on its flange, one thrown-object slot, a floor.

    python scene.py --picture docs/scene.png       # render the robot and all 30 objects to a PNG

`build_scene(num_worlds, objects, ...)` returns a finalized Newton model of `num_worlds` identical
worlds. Each world holds the robot (arm + hand as ONE articulation with a fixed base at the world
origin, which is the robot base frame) and one free object body whose shape set is switched per
world at reset time with Newton's body variants (`ModelBuilder.add_body_variants` +
`Model.select_body_variants`): one variant per (object, scale) pair. The floor is the plane z = 0.

Joint order (the simulator's DoF order, the action order, asserted in tests/test_robot.py):
    0-5    joint1 ... joint6                                (xArm6, base to flange)
    6-9    index_mcp_fwd, index_mcp_side, index_pip, index_dip
    10-13  middle_mcp_fwd, middle_mcp_side, middle_pip, middle_dip
    14-17  ring_mcp_fwd, ring_mcp_side, ring_pip, ring_dip
    18-21  thumb_cmc, thumb_axl, thumb_mcp, thumb_ipl          (LEAP joints 12-15)
    22-27  the object's free joint (3 linear, 3 angular)
The LEAP API orders each finger MCP-side, MCP-forward, PIP, DIP; the kinematic chain (and so the
simulator) has MCP-forward first. `LEAP_API_FROM_SIM` maps one to the other.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import warp as wp

wp.config.quiet = True

import newton  # noqa: E402

ROOT = os.path.dirname(os.path.abspath(__file__))
XARM_URDF = os.path.join(ROOT, "assets", "robots", "xarm6.urdf")
LEAP_URDF = os.path.join(ROOT, "assets", "robots", "leap_hand_right.urdf")
OBJECT_MANIFEST = os.path.join(ROOT, "assets", "objects", "manifest.json")

ARM_JOINTS = [f"joint{i}" for i in range(1, 7)]
FINGERS = ("index", "middle", "ring", "thumb")
HAND_JOINTS = [
    f"{f}_{j}" for f in FINGERS[:3] for j in ("mcp_fwd", "mcp_side", "pip", "dip")
] + ["thumb_cmc", "thumb_axl", "thumb_mcp", "thumb_ipl"]
ROBOT_JOINTS = ARM_JOINTS + HAND_JOINTS
NUM_ARM_DOFS, NUM_HAND_DOFS = 6, 16
NUM_ROBOT_DOFS = NUM_ARM_DOFS + NUM_HAND_DOFS
ACTION_GROUPS = {"arm": slice(0, NUM_ARM_DOFS), "hand": slice(NUM_ARM_DOFS, NUM_ROBOT_DOFS)}  # action columns
# sim index -> LEAP API index (per finger: side, forward, PIP, DIP; thumb 12-15 unchanged)
LEAP_API_FROM_SIM = [1, 0, 2, 3, 5, 4, 6, 7, 9, 8, 10, 11, 12, 13, 14, 15]

# The hand sits on the flange through a 20 mm adapter plate: the palm's back face lies on the
# adapter, the palm normal continues the flange's +z, and the fingers point along the flange's +x.
ADAPTER_THICKNESS = 0.02  # m
ADAPTER_RADIUS = 0.04  # m
ADAPTER_XFORM = wp.transform((0.0, 0.0, ADAPTER_THICKNESS), wp.quat_identity())  # flange -> palm

# A depth camera "behind the robot" (the paper's set-up): 0.6 m behind and 0.9 m above the base, looking forward
# along a level axis at the incoming throws, the reach box in the lower half of its 100 deg field of view.
CAMERA_POS = (-0.6, 0.0, 0.9)  # m, robot base frame
# m, a point the optical axis passes through (CatchEnvCfg.depth_camera_target's default). Level: the object's centre
# is in view for 99% of a full-range flight, against 71% aimed down at CAMERA_TARGET_FIRST, where 29% of it passed
# above the image (python docs/depth_visibility.py --geometry)
CAMERA_TARGET = (0.6, 0.0, 0.9)
CAMERA_TARGET_FIRST = (0.6, 0.0, 0.35)  # m, the aim until 2026-12-14: the students trained before then saw this view
CAMERA_FOV_DEG = 100.0  # deg, vertical field of view (paper)

# PD position control. Arm: our choice, stiff enough to hold any pose against gravity well inside
# the published efforts, critically damped-ish with the armature below. Hand: LEAP_Hand_Sim's
# pgain 3 N m/rad, dgain 0.1 N m s/rad; armature 0.0015 kg m^2 = XC330 rotor inertia x 288.35^2
# (MuJoCo Playground's LEAP model uses 0.00149).
ARM_KP = (3000.0, 3000.0, 2500.0, 800.0, 800.0, 400.0)  # N m/rad
ARM_KD = (150.0, 150.0, 120.0, 40.0, 40.0, 20.0)  # N m s/rad
ARM_ARMATURE = (0.1, 0.1, 0.05, 0.02, 0.02, 0.01)  # kg m^2, harmonic drives ~1:100 (our estimate)
HAND_KP = 3.0  # N m/rad
HAND_KD = 0.1  # N m s/rad
HAND_ARMATURE = 0.0015  # kg m^2

# Start poses (rad). Underhand (grid search over the DH model): palm centre at (0.31, 0, 0.35) m,
# palm up and tilted 30 deg toward the thrower, a basket under the falling object. Overhand (the
# human overhand catch; `python docs/overhand_diagnosis.py --pose-search`): palm centre at
# (0.30, 0, 0.42) m facing the thrower (+x), fingers up; a 74 deg turn of joint 5 (0.41 s at the
# published speed; `--throws`) tips the palm normal to z >= 0.95, a basket for the steep throws. Palm-down (grid search): palm centre
# at (0.29, 0, 0.45) m facing straight down, fingers forward; CatchEnvCfg.overhand_pose="palm_down"
# starts overhand throws there (issue 3's literal wording), from which the policy needs a 180 deg
# turn (~1 s) to catch the task's throws, which take 0.4-1.1 s.
ARM_HOME_UNDERHAND = (0.0, -0.16, -0.08, math.pi, 2.4, 0.0)
ARM_HOME_OVERHAND = (0.091, -0.842, -0.052, 0.169, -0.698, 0.240)
ARM_HOME_PALM_DOWN = (0.0, -0.64, -0.96, 0.0, 1.6, 0.0)
HAND_OPEN = (0.0,) * NUM_HAND_DOFS
# a power grasp around a ball in the palm (rad; three fingers, then the thumb): what the scripted catches close to
HAND_CLOSED = (1.3, 0.0, 1.1, 0.9) * 3 + (1.6, 1.2, 1.0, 0.8)

# Contact settings: shapes closer than RIGID_GAP produce contact candidates (the solver acts once
# they touch); robot shapes share collision group -1 (no self-collision), the object uses group 1.
RIGID_GAP = 0.01  # m
ROBOT_GROUP, OBJECT_GROUP = -1, 1
ROBOT_MU = 1.0  # LEAP fingertips are rubber-padded
# MuJoCo contact softness (timeconst s, damping ratio): 2x a 2.5 ms physics step, the stiffest
# MuJoCo advises (at the default 3.33 ms its refsafe raises it to 2 x dt, 6.7 ms); its default
# 0.02 s lets a 5 m/s ball sink ~2 cm into the palm before it stops
CONTACT_SOLREF = (0.005, 1.0)
SOLREF_MODE_RAW = 1  # Newton's mujoco:solref_mode that passes a shape's solref to MuJoCo as authored
OBJECT_MU = 0.8


def urdf_frames(path: str) -> dict[str, tuple[str, tuple[float, float, float]]]:
    """Named frames of a URDF: massless links on fixed joints -> (parent link, offset xyz)."""
    frames = {}
    for joint in ET.parse(path).getroot().findall("joint"):
        if joint.get("type") == "fixed":
            origin = joint.find("origin")
            xyz = tuple(float(v) for v in origin.get("xyz", "0 0 0").split())
            frames[joint.find("child").get("link")] = (joint.find("parent").get("link"), xyz)
    return frames


def camera_xform(target=CAMERA_TARGET) -> wp.transform:
    """The depth camera's pose in the robot base frame: at CAMERA_POS, looking at `target` (m)."""
    return look_at(CAMERA_POS, target)


def add_robot(builder: newton.ModelBuilder) -> dict:
    """Add the xArm6 + LEAP hand articulation; returns body indices and named frames."""
    robot_cfg = newton.ModelBuilder.ShapeConfig(mu=ROBOT_MU, collision_group=ROBOT_GROUP, gap=RIGID_GAP)
    saved_cfg = builder.default_shape_cfg
    builder.default_shape_cfg = robot_cfg
    builder.add_urdf(XARM_URDF, floating=False, enable_self_collisions=False, collapse_fixed_joints=True)
    flange = _find(builder, "link6")
    builder.add_shape_cylinder(
        flange,
        xform=wp.transform((0.0, 0.0, ADAPTER_THICKNESS / 2), wp.quat_identity()),
        radius=ADAPTER_RADIUS,
        half_height=ADAPTER_THICKNESS / 2,
        cfg=robot_cfg,
        label="adapter",
    )
    builder.add_urdf(
        LEAP_URDF,
        parent_body=flange,
        xform=ADAPTER_XFORM,
        floating=False,
        enable_self_collisions=False,
        collapse_fixed_joints=True,
    )
    builder.default_shape_cfg = saved_cfg
    # collapse_fixed_joints welds link_base to the world (its shapes become static) and the palm to
    # link6 (the palm's shapes ride on the flange body, offset by ADAPTER_XFORM)
    bodies = {name: _find(builder, name) for name in [f"link{i}" for i in range(1, 7)]}
    bodies["palm"] = bodies["link6"]
    for f in FINGERS:
        bodies[f"{f}_tip"] = _find(builder, f"{f}_tip")
    # dofs: gains, armature, limits are read from the URDF; targets start at the underhand home
    for dof in range(len(builder.joint_target_ke) - NUM_ROBOT_DOFS, len(builder.joint_target_ke)):
        k = dof - (len(builder.joint_target_ke) - NUM_ROBOT_DOFS)
        arm = k < NUM_ARM_DOFS
        builder.joint_target_ke[dof] = ARM_KP[k] if arm else HAND_KP
        builder.joint_target_kd[dof] = ARM_KD[k] if arm else HAND_KD
        builder.joint_armature[dof] = ARM_ARMATURE[k] if arm else HAND_ARMATURE
        builder.joint_target_mode[dof] = int(newton.JointTargetMode.POSITION)
    return bodies


def _find(builder, suffix: str) -> int:
    hits = [i for i, label in enumerate(builder.body_label) if label == suffix or label.endswith("/" + suffix)]
    if len(hits) != 1:
        raise KeyError(f"body {suffix!r}: found {len(hits)} matches in {builder.body_label}")
    return hits[-1]


def object_variant(entry: dict, scale: float, base_dir: str, priority: int = 0,
                   authored_solref: bool = True) -> newton.ModelBuilder:
    """A single-body builder for one manifest object at one uniform scale (mass scales with s^3).

    A variant switched into a world brings its shapes' MuJoCo attributes with it, so they are authored here:
    `authored_solref` gives its shapes CONTACT_SOLREF (False: none, so a switched-in variant falls back to MuJoCo's
    default 0.02 s, as every variant did before the thirty-fifth session); `priority` > 0 makes the object's friction
    its contacts' (MuJoCo's geom priority; at equal priority a contact takes the larger of the two shapes' mu)."""
    b = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(b)
    custom = {"mujoco:geom_priority": int(priority)}
    if authored_solref:
        custom.update({"mujoco:solref": wp.vec2(*CONTACT_SOLREF), "mujoco:solref_mode": SOLREF_MODE_RAW})
    inertia = np.asarray(entry["inertia"], float) * scale**5
    body = b.add_body(
        mass=float(entry["mass"]) * scale**3,
        com=wp.vec3(*[float(c) * scale for c in entry["com"]]),
        inertia=wp.mat33(*inertia.flatten().tolist()),
        label=f"{entry['name']}@{scale:g}",
        lock_inertia=True,
    )
    cfg = newton.ModelBuilder.ShapeConfig(density=0.0, mu=OBJECT_MU, collision_group=OBJECT_GROUP, gap=RIGID_GAP)
    for part in entry["collision"]:
        xf = wp.transform(tuple(float(p) * scale for p in part.get("pos", (0, 0, 0))), wp.quat(*part.get("quat", (0, 0, 0, 1))))
        kind = part["type"]
        if kind == "sphere":
            b.add_shape_sphere(body, xform=xf, radius=part["radius"] * scale, cfg=cfg, custom_attributes=custom)
        elif kind == "box":
            hx, hy, hz = (h * scale for h in part["half_extents"])
            b.add_shape_box(body, xform=xf, hx=hx, hy=hy, hz=hz, cfg=cfg, custom_attributes=custom)
        elif kind == "capsule":
            b.add_shape_capsule(body, xform=xf, radius=part["radius"] * scale, half_height=part["half_height"] * scale, cfg=cfg, custom_attributes=custom)
        elif kind == "cylinder":
            b.add_shape_cylinder(body, xform=xf, radius=part["radius"] * scale, half_height=part["half_height"] * scale, cfg=cfg, custom_attributes=custom)
        elif kind == "convex":
            vertices = _read_obj_vertices(os.path.join(base_dir, part["mesh"])) * scale
            mesh = newton.Mesh(vertices, _hull_indices(vertices), compute_inertia=False)
            b.add_shape_convex_hull(body, xform=xf, mesh=mesh, cfg=cfg, custom_attributes=custom)
        else:
            raise ValueError(f"object {entry['name']!r}: unknown collision part type {kind!r}")
    return b


def _read_obj_vertices(path: str) -> np.ndarray:
    with open(path) as f:
        return np.array([[float(v) for v in line.split()[1:4]] for line in f if line.startswith("v ")], dtype=np.float32)


def _hull_indices(vertices: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull

    return ConvexHull(vertices).simplices.astype(np.int32).flatten()


@dataclass
class Scene:
    """A finalized model plus the indices the environment needs (all per-world counts)."""

    model: newton.Model
    num_worlds: int
    variants: list[tuple[int, float]]  # variant id -> (object index in `objects`, scale)
    objects: list[dict]
    bodies_per_world: int
    body: dict  # name -> body index within a world (palm, <finger>_tip, link6, object, ...)
    frames: dict  # named frame -> (body name, local offset xyz)
    dofs_per_world: int
    coords_per_world: int
    object_shape_rows: int  # shape rows of the object slot per world
    shapes_per_world: int


def build_scene(
    num_worlds: int,
    objects: list[dict],
    scales: tuple[float, ...] = (1.0,),
    *,
    base_dir: str | None = None,
    device: str | None = None,
    ground: bool = True,
    object_priority: int = 0,
    object_solref: bool = True,
) -> Scene:
    """Build `num_worlds` worlds of robot + switchable object; returns the finalized `Scene`. `object_priority` and
    `object_solref`: the objects' contact attributes (object_variant's `priority` and `authored_solref`)."""
    if not objects:
        raise ValueError("build_scene needs at least one object")
    base_dir = base_dir or os.path.dirname(OBJECT_MANIFEST)
    env = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(env)
    env.rigid_gap = RIGID_GAP
    body = add_robot(env)
    variants = [(i, float(s)) for i in range(len(objects)) for s in scales]
    variant_builders = [object_variant(objects[i], s, base_dir, object_priority, object_solref) for i, s in variants]
    obj = env.add_body(xform=wp.transform((1.0, 0.0, 1.0), wp.quat_identity()), label="object")
    env.add_body_variants(obj, variant_builders)
    body["object"] = obj
    frames = {}
    for name, (parent, xyz) in urdf_frames(LEAP_URDF).items():
        if parent == "palm":  # palm frames move onto the flange body
            xyz = tuple(wp.transform_point(ADAPTER_XFORM, wp.vec3(*xyz)))
            parent = "link6"
        frames[name] = (parent, tuple(float(v) for v in xyz))
    scene = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(scene)
    scene.rigid_gap = RIGID_GAP
    scene.replicate(env, num_worlds)
    if ground:
        scene.add_ground_plane(cfg=newton.ModelBuilder.ShapeConfig(mu=0.8, gap=RIGID_GAP))
    model = scene.finalize(device=device)
    # (the rows of the object variants hold this only until a refresh switches a variant in: that brings the variant's
    # own attributes, which object_variant authors)
    solref = model.mujoco.solref.numpy()
    solref[:] = CONTACT_SOLREF
    model.mujoco.solref.assign(solref)
    model.mujoco.solref_mode.fill_(SOLREF_MODE_RAW)
    return Scene(
        model=model,
        num_worlds=num_worlds,
        variants=variants,
        objects=objects,
        bodies_per_world=env.body_count,
        body=body,
        frames=frames,
        dofs_per_world=env.joint_dof_count,
        coords_per_world=env.joint_coord_count,
        object_shape_rows=sum(1 for b in env.shape_body if b == obj),
        shapes_per_world=env.shape_count,
    )


class Physics:
    """Steps a `Scene`: MuJoCo-Warp solver fed by Newton's collision pipeline, one contact sensor.

    One `step()` advances one control period: `substeps` solver steps of `dt`, with collision
    detection before each of them (thrown objects move up to 9 m/s, 3 cm per 3.33 ms step, so contacts
    found once per control period would be stale by a finger's width). On CUDA the whole control
    step, the contact sensor included, is one captured CUDA graph; on CPU it runs eagerly unless
    `graph=True`.

    Contact sensing: `sensor` measures the force on each world's object from every robot shape and
    from the floor; `force_matrix[w * n_cols + j]` (flattened (worlds, n_cols)) with column 0 the
    floor and columns 1.. the robot shapes in `robot_shape_order`.
    """

    def __init__(
        self,
        scene: Scene,
        *,
        dt: float = 0.02 / 6,
        substeps: int = 6,
        iterations: int = 20,
        ls_iterations: int = 15,
        njmax: int = 160,
        nconmax: int = 48,
        cone: str = "elliptic",
        impratio: float = 10.0,
        speculative: bool = True,
        collide_every: int = 1,
        graph: bool | None = None,
    ):
        self.scene = scene
        model = scene.model
        self.model, self.dt, self.substeps, self.collide_every = model, dt, substeps, collide_every
        self.speculative = speculative
        self.solver = newton.solvers.SolverMuJoCo(
            model,
            use_mujoco_contacts=False,
            use_speculative_contacts=speculative,
            solver="newton",
            integrator="implicitfast",
            cone=cone,
            impratio=impratio,
            iterations=iterations,
            ls_iterations=ls_iterations,
            njmax=njmax,
            nconmax=nconmax,
        )
        # An unconverged line search or solve is a slightly less exact step, not an error: it is still flagged in the
        # OVERFLOW observable (env.py's info["overflow"] counts only the capacity bits, info["solver_unconverged"] the
        # iteration cap), but the solver's per-step printf would flood a training log with one line per world and
        # step (864 lines in 7 minutes on an H100).
        import mujoco_warp
        self.solver.mjw_model.opt.warn_overflow &= ~int(mujoco_warp.OverflowType.LS_ITERATIONS
                                                        | mujoco_warp.OverflowType.ITERATIONS)
        self.pipeline = newton.CollisionPipeline(
            model,
            rigid_contact_max=self.solver.get_max_contact_count(),
            soft_contact_max=0,
            speculative_contact_gap_max=0.05 if speculative else None,
            verify_buffers=False,
        )
        self.contacts = self.pipeline.contacts()
        self.state_0, self.state_1 = model.state(), model.state()
        self.control = model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, self.state_0)
        # object <- (floor, robot shapes): one row per world
        obj = [w * scene.bodies_per_world + scene.body["object"] for w in range(scene.num_worlds)]
        robot_shapes = [i for i, b in enumerate(model.shape_body.numpy()) if b >= 0 and b % scene.bodies_per_world != scene.body["object"]]
        ground = [i for i, b in enumerate(model.shape_body.numpy()) if b < 0 and model.shape_world.numpy()[i] < 0]
        self.sensor = newton.sensors.SensorContact(
            model,
            sensing_bodies=obj,
            counterpart_shapes=ground + robot_shapes,
            measure_total=False,
            request_contact_attributes=False,
        )
        kinds = set(self.sensor.solver_observable_kinds)
        kinds |= {self.solver.ObservableKind.OVERFLOW, self.solver.ObservableKind.QFRC_ACTUATOR}
        self.observables = self.solver.observables(kinds=kinds, contacts=self.contacts)
        self.n_cols = self.sensor.force_matrix.shape[1]
        row0 = self.sensor.counterpart_indices[0]
        self.robot_shape_order = list(row0[1:])  # world-0 shape indices of columns 1..
        self.graph = None
        use_graph = model.device.is_cuda if graph is None else graph
        self._simulate()  # compiles every kernel before any capture
        if use_graph:
            with wp.ScopedCapture(device=model.device) as capture:
                self._simulate()
            self.graph = capture.graph

    def _collide(self):
        # speculative contacts widen the detection gap by |v| times the time to the next collide
        self.pipeline.collide(self.state_0, self.contacts, dt=self.dt * self.collide_every if self.speculative else None)

    def _simulate(self):
        for k in range(self.substeps):
            if k % self.collide_every == 0:
                self._collide()
            self.state_0.clear_forces()
            last = k == self.substeps - 1
            self.solver.step(self.state_0, self.state_1, self.control, self.contacts, self.dt, observables=self.observables if last else None)
            self.state_0, self.state_1 = self.state_1, self.state_0
        if self.substeps % 2:  # a captured graph bakes buffer pointers: end in the same state object
            self.state_1.assign(self.state_0)
            self.state_0, self.state_1 = self.state_1, self.state_0
        self.sensor.update(self.state_0, self.contacts, observables=self.observables)

    def step(self):
        if self.graph is not None:
            wp.capture_launch(self.graph)
        else:
            self._simulate()

    def _collide_passes(self):  # the collision passes of one _simulate(), without the solver
        for _ in range(0, self.substeps, self.collide_every):
            self._collide()

    def time_collision(self, control_steps: int) -> float:
        """Seconds that the collision passes of `control_steps` control steps take alone, from the current state
        (the state does not move; the contacts end as the next step would find them). A profiling aid: what
        share of `step()` is collision detection, the rest being the solver and the contact sensor."""
        graph = None
        if self.graph is not None:  # timed as the step runs them: captured, without per-launch host cost
            with wp.ScopedCapture(device=self.model.device) as capture:
                self._collide_passes()
            graph = capture.graph
        wp.synchronize_device(self.model.device)
        t0 = time.perf_counter()
        for _ in range(control_steps):
            wp.capture_launch(graph) if graph is not None else self._collide_passes()
        wp.synchronize_device(self.model.device)
        return time.perf_counter() - t0


def resolve_manifest(path: str) -> str:
    """A manifest path as given if it exists; a relative one may also be relative to the repository. A path a run
    saved in another checkout of this repository (".../assets/objects/manifest.json", missing here) means this
    checkout's manifest, so checkpoints trained elsewhere resume and distil here. Otherwise the path unchanged (the
    loader then names it in its error)."""
    if os.path.exists(path):
        return path
    if not os.path.isabs(path) and os.path.exists(os.path.join(ROOT, path)):
        return os.path.join(ROOT, path)
    if os.path.normpath(path).endswith(os.path.join("assets", "objects", "manifest.json")):
        print(f"note: manifest {path} (saved by a run in another checkout) is not here: using {OBJECT_MANIFEST}",
              file=sys.stderr)
        return OBJECT_MANIFEST
    return path


def load_objects(manifest: str = OBJECT_MANIFEST, split: str | None = None) -> tuple[list[dict], str]:
    """Objects of a manifest (optionally one split), validated; returns (objects, manifest dir)."""
    from assets.make_objects import load_manifest

    manifest = resolve_manifest(manifest)
    data = load_manifest(manifest)
    objs = [o for o in data["objects"] if split is None or o["split"] == split]
    if not objs:
        raise ValueError(f"manifest {manifest}: no objects with split {split!r}")
    return objs, os.path.dirname(os.path.abspath(manifest))


def look_at(pos, target) -> wp.transform:
    """Camera pose at `pos` looking at `target` (Newton cameras look along local -z, +y up)."""
    pos = np.array(pos, float)
    fwd = np.array(target, float) - pos
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    q = wp.quat_from_matrix(wp.mat33(*np.stack([right, up, -fwd], axis=1).flatten().tolist()))
    return wp.transform(tuple(pos), q)


def render_picture(path: str, width: int = 1280, height: int = 720, device: str | None = None) -> None:
    """The robot in its underhand start pose and all manifest objects on the floor, in colour, to PNG."""
    from PIL import Image

    objects, base_dir = load_objects()
    b = newton.ModelBuilder()
    add_robot(b)
    palette = [(0.85, 0.33, 0.10), (0.93, 0.69, 0.13), (0.47, 0.67, 0.19), (0.30, 0.75, 0.93), (0.49, 0.18, 0.56)]
    cols = 6
    for k, entry in enumerate(objects):
        row, col = divmod(k, cols)
        x, y = 0.75 + 0.3 * row, (col - (cols - 1) / 2) * 0.3
        z = entry["bbox"][2] + 0.001
        with open(os.path.join(base_dir, entry["visual_mesh"])) as f:
            lines = f.read().splitlines()
        verts = np.array([[float(v) for v in ln.split()[1:4]] for ln in lines if ln.startswith("v ")], np.float32)
        faces = np.array([[int(t.split("/")[0]) - 1 for t in ln.split()[1:4]] for ln in lines if ln.startswith("f ")], np.int32)
        color = (0.8, 0.8, 0.8) if entry["split"] == "novel" else palette[k % len(palette)]
        b.add_shape_mesh(-1, xform=wp.transform((x, y, z), wp.quat_identity()), mesh=newton.Mesh(verts, faces.flatten()),
                         cfg=newton.ModelBuilder.ShapeConfig(density=0.0, collision_group=0), color=color)
    b.add_ground_plane()
    model = b.finalize(device=device)
    q = model.joint_q.numpy()
    q[:NUM_ARM_DOFS] = ARM_HOME_UNDERHAND
    model.joint_q.assign(q)
    state = model.state()
    newton.eval_fk(model, model.joint_q, model.joint_qd, state)
    model.bvh_refit_shapes(state)
    cam = newton.sensors.SensorCamera(model, load_textures=False)
    rays = newton.sensors.SensorCamera.compute_camera_rays_pinhole(width, height, camera_fov=math.radians(45.0), device=model.device)
    image = cam.allocate_image_color(1, width, height)
    tf = wp.array([look_at((-0.2, -1.35, 1.05), (0.85, 0.05, 0.2))], dtype=wp.transformf, device=model.device)
    cam.update(state, tf, rays, color_image=image)
    rgba = image.numpy()[0].view(np.uint8).reshape(height, width, 4)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    Image.fromarray(rgba[..., :3]).save(path)
    print("wrote", path)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--picture", default=os.path.join(ROOT, "docs", "scene.png"))
    parser.add_argument("--device", default=None)
    args = parser.parse_args()
    wp.config.enable_backward = False
    render_picture(args.picture, device=args.device)


if __name__ == "__main__":
    main()
