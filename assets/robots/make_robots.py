"""Writes the two robot models of this project, from published numbers only.

    python assets/robots/make_robots.py        # rewrites xarm6.urdf and leap_hand_right.urdf

Sources (collected in ../shared/reference/anchors.md §4):
- xArm6: UFactory's standard DH table, the joint origins, limits (rad), velocity limit (pi rad/s,
  "180 deg/s" in the user manual) and efforts (50, 50, 32, 32, 32, 20 N m), and the link masses,
  centres of mass and inertia tensors published with UFactory's xArm6 description.
- LEAP hand (right): Shaw, Agarwal, Pathak, RSS 2023, and its published model: 16 revolute joints,
  per-finger joint ranges, link offsets (42.6, 24.5, 36.1 mm and a ~50 mm fingertip; thumb 19.3,
  22.3, 46.6 mm), link masses (palm 0.237 kg, finger 0.044/0.032/0.037/0.016 kg, thumb
  0.032/0.003/0.038/0.049 kg), velocity 8.48 rad/s (= 81 rpm, the XC330-M288-T no-load speed at 5 V).

Collision geometry is our own: primitives (capsules, cylinders, boxes, spheres) sized to cover the
real links. The LEAP kinematics is a simplified chain of our own with the published offsets laid
along each straight finger; it keeps the published joint order, ranges, masses and lengths, not the
CAD frames. Nothing here is copied from another project's model files.
"""

from __future__ import annotations

import math
import os

HERE = os.path.dirname(os.path.abspath(__file__))
PI = math.pi

# ----------------------------------------------------------------------------------------------
# xArm6
# ----------------------------------------------------------------------------------------------
XARM_VELOCITY = PI  # rad/s, UFactory user manual §8.1: max joint speed 180 deg/s
# (name, parent, child, origin xyz (m), origin rpy (rad), lower, upper (rad), effort (N m))
XARM_JOINTS = [
    ("joint1", "link_base", "link1", (0, 0, 0.267), (0, 0, 0), -2 * PI, 2 * PI, 50.0),
    ("joint2", "link1", "link2", (0, 0, 0), (-PI / 2, 0, 0), -2.059, 2.0944, 50.0),
    ("joint3", "link2", "link3", (0.0535, -0.2845, 0), (0, 0, 0), -3.927, 0.19198, 32.0),
    ("joint4", "link3", "link4", (0.0775, 0.3425, 0), (-PI / 2, 0, 0), -2 * PI, 2 * PI, 32.0),
    ("joint5", "link4", "link5", (0, 0, 0), (PI / 2, 0, 0), -1.69297, PI, 32.0),
    ("joint6", "link5", "link6", (0.076, 0.097, 0), (-PI / 2, 0, 0), -2 * PI, 2 * PI, 20.0),
]
# (mass kg, com xyz m, inertia ixx ixy ixz iyy iyz izz kg m^2), UFactory's published values
XARM_INERTIALS = {
    "link_base": (2.7, (0.0, 0.0, 0.09103), (0.00494875, -3.5e-06, 1.25e-05, 0.00494174, 1.67e-06, 0.002219)),
    "link1": (2.16, (-0.002, 0.02692, -0.01332), (0.00539427, 1.095e-05, 1.635e-06, 0.0048979, 0.000793, 0.00311573)),
    "link2": (1.71, (0.03531, -0.21398, 0.03386), (0.0248674, -0.00430651, -0.00067797, 0.00485548, 0.00457245, 0.02387827)),
    "link3": (1.384, (0.06781, 0.10749, 0.01457), (0.0053694, 0.0014185, -0.00092094, 0.0032423, -0.00169178, 0.00501731)),
    "link4": (1.115, (-0.00021, 0.02578, -0.02538), (0.00439263, 5.028e-05, 1.374e-05, 0.0040077, 0.00045338, 0.00110321)),
    "link5": (1.275, (0.05428, 0.01781, 0.00543), (0.001202758, 0.000492428, -0.00039147, 0.0022876, -0.0001235, 0.0026866)),
    "link6": (0.1096, (0.0, 0.00064, -0.00952), (4.5293e-05, 0.0, 0.0, 4.8111e-05, 0.0, 7.9715e-05)),
}
# Collision primitives in each link's frame, sized from the xArm6 drawings (link diameter ~9-10 cm).
# ("capsule", radius, p0, p1) runs between two points; ("cylinder", radius, p0, p1) likewise.
XARM_COLLISION = {
    "link_base": [("cylinder", 0.065, (0, 0, 0.0), (0, 0, 0.16))],
    "link1": [("cylinder", 0.055, (0, 0, -0.11), (0, 0, 0.035)), ("capsule", 0.05, (0, 0, 0.0), (0, 0.06, 0.0))],
    "link2": [("capsule", 0.047, (0, 0, 0.0), (0.0535, -0.2845, 0.0)), ("cylinder", 0.05, (0, 0, 0.0), (0, 0, 0.11))],
    "link3": [("capsule", 0.045, (0, 0, 0.0), (0.0775, 0.0, 0.0)), ("capsule", 0.042, (0.0775, 0.03, 0.0), (0.0775, 0.20, 0.0))],
    "link4": [("capsule", 0.04, (0, 0, -0.14), (0, 0, -0.02))],
    "link5": [("capsule", 0.04, (0, 0, 0.0), (0.076, 0.0, 0.0)), ("cylinder", 0.038, (0.076, 0.0, 0.0), (0.076, 0.07, 0.0))],
    "link6": [("cylinder", 0.0375, (0, 0, -0.02), (0, 0, 0.0))],
}

# ----------------------------------------------------------------------------------------------
# LEAP hand (right). Hand frame `palm`: origin at the centre of the palm's back face (where the
# adapter mounts), +x along the fingers, +z the palm normal (out of the inner face), y = z cross x.
# For a right hand with this frame the thumb sits on the -y side.
# ----------------------------------------------------------------------------------------------
LEAP_VELOCITY = 8.48  # rad/s: XC330-M288-T no-load speed, 81 rpm at 5 V
LEAP_EFFORT = 0.93  # N m: XC330-M288-T stall torque at 5.0 V / 1.80 A (the hand runs on 5 V)
PALM_HALF = (0.051, 0.060, 0.023)  # m, palm collision box spans ~102 x 120 x 46 mm
PALM_THICK = 2 * PALM_HALF[2]
FINGER_Y = {"index": -0.0454, "middle": 0.0, "ring": 0.0454}  # m, bases 45.4 mm apart
FINGER_BASE_X = 0.046  # m: finger bases at the distal edge of the palm
FINGER_BASE_Z = PALM_THICK - 0.012  # m: the MCP motors sit inside the palm's inner face
# Finger: (joint suffix, child link, offset from the previous joint along +x (m), axis, lower, upper, mass)
# Chain order as in the published model: MCP-forward first, then MCP-side, PIP, DIP.
FINGER_CHAIN = [
    ("mcp_fwd", "mcp", 0.0, (0, -1, 0), -0.314, 2.23, 0.044),
    ("mcp_side", "pip", 0.0426, (0, 0, 1), -1.047, 1.047, 0.032),
    ("pip", "dip", 0.0245, (0, -1, 0), -0.506, 1.885, 0.037),
    ("dip", "tip", 0.0361, (0, -1, 0), -0.366, 2.042, 0.016),
]
FINGERTIP_LENGTH = 0.050  # m, DIP axis to the end of the fingertip pad
# Thumb (LEAP_Hand_Sim robot.urdf limit set for joints 12-15, the one the LEAP API's sim limits use).
# At zero it lies in the palm plane pointing along -y. Its local frame is the palm's turned by -90 deg
# about z, so as for the fingers (0,-1,0) flexes toward the palm side: CMC swings the thumb up over
# the palm face, the axial joint turns it toward the fingertips, MCP and IP curl it across the palm.
THUMB_BASE = (-0.012, -PALM_HALF[1] + 0.004, PALM_THICK - 0.016)
THUMB_CHAIN = [
    ("cmc", "base", 0.0, (0, -1, 0), -0.349, 2.094, 0.032),
    ("axl", "proximal", 0.0193, (0, 0, 1), -0.47, 2.443, 0.003),
    ("mcp", "medial", 0.0223, (0, -1, 0), -1.20, 1.90, 0.038),
    ("ipl", "tip", 0.0466, (0, -1, 0), -1.34, 1.88, 0.049),
]
THUMB_TIP_LENGTH = 0.050  # m
PHALANX_RADIUS = 0.011  # m, the LEAP phalanges are ~22 mm thick
TIP_RADIUS = 0.012  # m, fingertip pad sphere
PALM_MASS = 0.237  # kg


def _fmt(v):
    return " ".join(f"{x:.9g}" for x in v)


def _inertia_xml(mass, com, inertia):
    ixx, ixy, ixz, iyy, iyz, izz = inertia
    return (
        f'    <inertial>\n      <origin xyz="{_fmt(com)}" rpy="0 0 0"/>\n      <mass value="{mass:.9g}"/>\n'
        f'      <inertia ixx="{ixx:.9g}" ixy="{ixy:.9g}" ixz="{ixz:.9g}" iyy="{iyy:.9g}" iyz="{iyz:.9g}" izz="{izz:.9g}"/>\n'
        "    </inertial>\n"
    )


def _segment_origin(p0, p1):
    """Origin (xyz, rpy) that puts a z-axis primitive between p0 and p1, and its length."""
    d = [b - a for a, b in zip(p0, p1)]
    length = math.sqrt(sum(x * x for x in d))
    mid = [(a + b) / 2 for a, b in zip(p0, p1)]
    ux, uy, uz = (x / length for x in d)
    # rotate +z onto u: pitch about y then roll about x (URDF rpy = fixed-axis x, y, z)
    pitch = math.atan2(ux, math.sqrt(uy * uy + uz * uz))
    roll = math.atan2(-uy, uz)
    return mid, (roll, pitch, 0.0), length


def _collision_xml(kind, radius, p0, p1, name):
    mid, rpy, length = _segment_origin(p0, p1)
    if kind == "capsule":  # Newton's URDF importer reads capsule height = cylinder part, without caps
        geom = f'<capsule radius="{radius:.9g}" height="{length:.9g}"/>'
    else:
        geom = f'<cylinder radius="{radius:.9g}" length="{length:.9g}"/>'
    return (
        f'    <collision name="{name}">\n      <origin xyz="{_fmt(mid)}" rpy="{_fmt(rpy)}"/>\n'
        f"      <geometry>{geom}</geometry>\n    </collision>\n"
    )


def _box_xml(half, center, name):
    size = [2 * h for h in half]
    return (
        f'    <collision name="{name}">\n      <origin xyz="{_fmt(center)}" rpy="0 0 0"/>\n'
        f'      <geometry><box size="{_fmt(size)}"/></geometry>\n    </collision>\n'
    )


def _sphere_xml(radius, center, name):
    return (
        f'    <collision name="{name}">\n      <origin xyz="{_fmt(center)}" rpy="0 0 0"/>\n'
        f'      <geometry><sphere radius="{radius:.9g}"/></geometry>\n    </collision>\n'
    )


def _joint_xml(name, parent, child, xyz, rpy, axis, lower, upper, effort, velocity):
    return (
        f'  <joint name="{name}" type="revolute">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>\n    <axis xyz="{_fmt(axis)}"/>\n'
        f'    <limit lower="{lower:.9g}" upper="{upper:.9g}" effort="{effort:.9g}" velocity="{velocity:.9g}"/>\n'
        "  </joint>\n"
    )


def xarm6_urdf() -> str:
    out = ['<?xml version="1.0"?>\n<!-- Generated by assets/robots/make_robots.py: do not edit by hand. -->\n']
    out.append('<robot name="xarm6">\n')
    for link, (mass, com, inertia) in XARM_INERTIALS.items():
        out.append(f'  <link name="{link}">\n')
        out.append(_inertia_xml(mass, com, inertia))
        for k, (kind, radius, p0, p1) in enumerate(XARM_COLLISION[link]):
            out.append(_collision_xml(kind, radius, p0, p1, f"{link}_col{k}"))
        out.append("  </link>\n")
    for name, parent, child, xyz, rpy, lower, upper, effort in XARM_JOINTS:
        out.append(_joint_xml(name, parent, child, xyz, rpy, (0, 0, 1), lower, upper, effort, XARM_VELOCITY))
    out.append("</robot>\n")
    return "".join(out)


def _capsule_inertia(mass, radius, length):
    """Solid-cylinder inertia about the centre for a link of the given size along x (kg m^2)."""
    ixx = 0.5 * mass * radius**2
    iyy = izz = mass * (3 * radius**2 + length**2) / 12.0
    return (ixx, 0.0, 0.0, iyy, 0.0, izz)


def leap_hand_urdf() -> str:
    out = ['<?xml version="1.0"?>\n<!-- Generated by assets/robots/make_robots.py: do not edit by hand. -->\n']
    out.append('<robot name="leap_hand_right">\n')
    hx, hy, hz = PALM_HALF
    palm_center = (0.0, 0.0, hz)
    palm_inertia = (
        PALM_MASS * (hy**2 + hz**2) / 3.0, 0.0, 0.0, PALM_MASS * (hx**2 + hz**2) / 3.0, 0.0, PALM_MASS * (hx**2 + hy**2) / 3.0
    )
    out.append('  <link name="palm">\n')
    out.append(_inertia_xml(PALM_MASS, palm_center, palm_inertia))
    # The inner face (z = 2 hz) is the catching surface; the back plate is its own shape so that
    # contacts on the back of the hand can be told apart (outer_hand_contact).
    out.append(_box_xml((hx, hy, hz - 0.004), (0.0, 0.0, hz + 0.004), "palm_inner"))
    out.append(_box_xml((hx, hy, 0.004), (0.0, 0.0, 0.004), "palm_back"))
    out.append("  </link>\n")
    joints = []

    def chain(prefix, base_xyz, base_rpy, links, tip_length):
        parent = "palm"
        for k, (jname, lname, offset, axis, lower, upper, mass) in enumerate(links):
            child = f"{prefix}_{lname}"
            xyz = base_xyz if k == 0 else (offset, 0.0, 0.0)
            rpy = base_rpy if k == 0 else (0.0, 0.0, 0.0)
            joints.append(_joint_xml(f"{prefix}_{jname}", parent, child, xyz, rpy, axis, lower, upper, LEAP_EFFORT, LEAP_VELOCITY))
            seg = links[k + 1][2] if k + 1 < len(links) else tip_length
            out.append(f'  <link name="{child}">\n')
            out.append(_inertia_xml(mass, (seg / 2, 0, 0), _capsule_inertia(mass, PHALANX_RADIUS, seg)))
            if k + 1 < len(links):
                if seg > 2 * PHALANX_RADIUS:
                    out.append(_collision_xml("capsule", PHALANX_RADIUS, (PHALANX_RADIUS, 0, 0), (seg - PHALANX_RADIUS, 0, 0), f"{child}_col"))
                else:  # a short motor block: a sphere covers it
                    out.append(_sphere_xml(PHALANX_RADIUS, (seg / 2, 0, 0), f"{child}_col"))
            else:
                pad = tip_length - TIP_RADIUS
                out.append(_collision_xml("capsule", PHALANX_RADIUS, (PHALANX_RADIUS, 0, 0), (pad - 0.006, 0, 0), f"{child}_col"))
                out.append(_sphere_xml(TIP_RADIUS, (pad, 0, 0), f"{child}_pad"))
            out.append("  </link>\n")
            parent = child

    for finger, y in FINGER_Y.items():
        chain(finger, (FINGER_BASE_X, y, FINGER_BASE_Z), (0.0, 0.0, 0.0), FINGER_CHAIN, FINGERTIP_LENGTH)
    # the thumb's local +x points along the palm's -y at zero
    chain("thumb", THUMB_BASE, (0.0, 0.0, -PI / 2), THUMB_CHAIN, THUMB_TIP_LENGTH)
    out.extend(joints)
    # Named frames (massless links on fixed joints; the scene builder reads them and collapses them):
    # palm_center: centre of the palm's inner face, its +z is the palm normal;
    # <finger>_fingertip: centre of each fingertip pad sphere.
    frames = [("palm_center", "palm", (0.0, 0.0, PALM_THICK))]
    for finger in list(FINGER_Y) + ["thumb"]:
        length = THUMB_TIP_LENGTH if finger == "thumb" else FINGERTIP_LENGTH
        frames.append((f"{finger}_fingertip", f"{finger}_tip", (length - TIP_RADIUS, 0.0, 0.0)))
    for name, parent, xyz in frames:
        out.append(f'  <link name="{name}"/>\n')
        out.append(
            f'  <joint name="{name}_frame" type="fixed">\n    <parent link="{parent}"/>\n    <child link="{name}"/>\n'
            f'    <origin xyz="{_fmt(xyz)}" rpy="0 0 0"/>\n  </joint>\n'
        )
    out.append("</robot>\n")
    return "".join(out)


def main():
    for name, text in (("xarm6.urdf", xarm6_urdf()), ("leap_hand_right.urdf", leap_hand_urdf())):
        with open(os.path.join(HERE, name), "w") as f:
            f.write(text)
        print("wrote", os.path.join(HERE, name))


if __name__ == "__main__":
    main()
