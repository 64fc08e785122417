"""Generate the 30-object library used for catching (visual meshes, collision parts, manifest).

Run from the repository root::

    python assets/make_objects.py            # (re)writes assets/objects/
    python assets/make_objects.py --out DIR  # writes the same library into DIR

What it does
------------
Builds 30 rigid objects with manifold3d CSG (plus a few hand-built / trimesh meshes), writes
    <out>/meshes/<name>.obj                visual mesh (watertight, <= 2000 triangles)
    <out>/meshes/parts/<name>_<part>.obj   per-material sub-meshes of multi-density objects
    <out>/collision/<name>_<k>.obj         convex collision hulls (<= 64 vertices each)
    <out>/manifest.json                    the object list (see below)
and computes mass, centre of mass and inertia from the written (rounded) visual mesh and the
stated densities (multi-material objects: per part, combined with the parallel-axis theorem).

The output is byte-for-byte reproducible with the same numpy/scipy builds: fixed seeds
(numpy.random.default_rng), OBJ text written here with fixed "%.7f" coordinates (0.1 micrometre),
manifest floats rounded to 6 significant digits, sorted JSON keys, no timestamps.  Under other
builds a hull simplified to the 64-vertex cap may pick other vertices (LAPACK's eigenvectors and
qhull steer the greedy pick): numpy 2.4.6 / scipy 1.17.1 changed 4 of them, each the same solid
to 0.13% of volume and 0.7 mm of extent (tests/test_objects.py checks that bound).  Stale *.obj
files in the three mesh folders of <out> are removed, so the folder always mirrors the current
library.

Object frame: the origin is the centre of the visual mesh's axis-aligned bounding box; all
geometry (visual, parts, collision) is expressed in that frame.  Units are SI (m, kg, kg*m^2).

Collision parts (list per object, at most 8 parts):
    {"type": "sphere",   "radius", "pos", "quat"}
    {"type": "box",      "half_extents": [hx, hy, hz], "pos", "quat"}
    {"type": "capsule",  "radius", "half_height", "pos", "quat"}  axis = part-local +Z,
    {"type": "cylinder", "radius", "half_height", "pos", "quat"}  half_height excludes caps
    {"type": "convex",   "mesh": "collision/<name>_<k>.obj", "pos": [0,0,0], "quat": [0,0,0,1]}
quat order is (x, y, z, w) (Warp's convention); mesh paths are relative to the manifest's folder.
Exact primitives are used where the shape is one; non-convex shapes are hand-decomposed
along their construction (torus: 8 sector hulls, mug: bottom disc + 6 wall sectors + handle
hull, ...).  Hulls with more than 64 vertices are simplified greedily and then scaled about
their centroid just enough to contain the original hull again (coverage is kept).

Object choice (train: 12, in curriculum order simple -> complex; novel: 18, differ in SHAPE)
-------------------------------------------------------------------------------------------
train: ball, cuboid, cylinder, capsule, cone, rock_a (convex hull of seeded random points),
       rod (thin, aspect ~17), plate (thin, aspect 25), bottle (body + shoulder cone + neck),
       torus, hammer (steel head / wood handle: off-centre COM), mug (non-convex, handle).
novel: ellipsoid, hex_prism, pyramid, icosahedron (die), tri_prism, wedge (door stop),
       star_prism, l_shape, t_shape, cross (3-D jack), dumbbell, spray_can (body + dome +
       nozzle), flashlight (body + wider head, two densities), mallet (cylindrical rubber head),
       banana (tapered curved tube), frying_pan (thin-walled disc + handle, aluminium/wood),
       rock_b (flat slab, noise-displaced icosphere), rock_c (elongated, noise icosphere).
The only category shared by both splits is "rock", and the novel rocks have very different
aspect ratios (flat slab ~7:1:0.25, elongated ~3:1:1) from the compact train rock (~1.5:1:1).

Densities (kg/m^3): rubber 1100, wood 700, plastic 950, ceramic 2300, steel 7800,
aluminium 2700, stone 2600.  Effective (hollow / partly filled) densities, applied to the
solid visual volume: plastic bottle partly filled with water 300, aerosol can with contents
600, flashlight body (aluminium tube + batteries) 1400, flashlight head (hollow reflector +
lens) 900.

The environment imports ``load_manifest`` (``from assets.make_objects import load_manifest``),
which validates a manifest (this one or a user's, in any folder) and raises ValueError naming
the object and field on bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import numpy as np

CM = 0.01  # construction dimensions below are written in centimetres
MAX_HULL_VERTS = 64
MAX_PARTS = 8
MAX_VISUAL_FACES = 2000

DENSITY = {
    "rubber": 1100.0,
    "wood": 700.0,
    "plastic": 950.0,
    "ceramic": 2300.0,
    "steel": 7800.0,
    "aluminium": 2700.0,
    "stone": 2600.0,
    "bottle_effective": 300.0,  # thin PET wall, partly filled with water
    "aerosol_effective": 600.0,  # aluminium can with propellant + contents
    "flashlight_body_effective": 1400.0,  # aluminium tube with batteries
    "flashlight_head_effective": 900.0,  # hollow reflector + lens
}

FRAME_SENTENCE = (
    "Origin at the centre of the visual mesh's axis-aligned bounding box, axes as in the mesh "
    "files; com, inertia (about the com), bbox and all collision parts are expressed in this frame."
)
SPLITS = ("train", "novel")
PRIMITIVE_TYPES = ("sphere", "box", "capsule", "cylinder", "convex")

# ----------------------------------------------------------------------------- helpers (numbers)


def _r6(x: float) -> float:
    """Round to 6 significant digits (and turn -0.0 into 0.0)."""
    x = float(x)
    if x == 0.0 or not math.isfinite(x):
        return 0.0 if x == 0.0 else x
    y = float(f"{x:.6g}")
    return 0.0 if y == 0.0 else y


def _r6v(v, zero_below: float = 0.0):
    return [_r6(0.0 if abs(float(x)) < zero_below else x) for x in np.asarray(v, float).ravel()]


def _fmt_coord(x: float) -> str:
    s = f"{x:.7f}"
    return "0.0000000" if s == "-0.0000000" else s


SQ = math.sqrt(0.5)
QUAT_ID = (0.0, 0.0, 0.0, 1.0)
QUAT_Z_TO_X = (0.0, SQ, 0.0, SQ)  # rotation of +90 deg about y: local +Z -> world +X
QUAT_Z_TO_Y = (-SQ, 0.0, 0.0, SQ)  # rotation of -90 deg about x: local +Z -> world +Y


# ----------------------------------------------------------------------------- helpers (meshes)


def _m():
    import manifold3d

    return manifold3d


def man_from_mesh(V, F):
    m3 = _m()
    mesh = m3.Mesh64(
        vert_properties=np.ascontiguousarray(V, dtype=np.float64),
        tri_verts=np.ascontiguousarray(F, dtype=np.uint64),
    )
    man = m3.Manifold(mesh)
    if man.is_empty():
        raise RuntimeError(f"mesh is not a valid manifold: {man.status()}")
    return man


def man_to_arrays(man):
    mesh = man.to_mesh64()
    V = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].copy()
    F = np.asarray(mesh.tri_verts, dtype=np.int64).copy()
    return V, F


def cyl(r, h, n=48, z0=0.0, r_top=None):
    """Cylinder (or frustum) along +z from z0 to z0+h (centimetres in, metres out)."""
    m3 = _m()
    rt = -1.0 if r_top is None else r_top * CM
    return m3.Manifold.cylinder(h * CM, r * CM, rt, n, False).translate((0.0, 0.0, z0 * CM))


def box(sx, sy, sz, center=(0.0, 0.0, 0.0)):
    m3 = _m()
    return m3.Manifold.cube((sx * CM, sy * CM, sz * CM), True).translate(tuple(c * CM for c in center))


def sphere(r, n=40, center=(0.0, 0.0, 0.0)):
    m3 = _m()
    return m3.Manifold.sphere(r * CM, n).translate(tuple(c * CM for c in center))


def revolve(profile_rz, n=48):
    """Solid of revolution about +z of a closed (r, z) polygon given in centimetres."""
    m3 = _m()
    pts = np.asarray(profile_rz, dtype=np.float64) * CM
    area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    if area < 0:
        pts = pts[::-1].copy()
    return m3.CrossSection([pts]).revolve(n)


def hull_points_man(points):
    m3 = _m()
    return m3.Manifold.hull_points(np.ascontiguousarray(points, dtype=np.float64))


def _hull_scale_needed(Q, P):
    """Per point of P: the factor by which hull(Q), scaled about Q's vertex centroid, must grow
    to contain it (<= 1 for points already inside)."""
    from scipy.spatial import ConvexHull

    c = Q.mean(axis=0)
    h = ConvexHull(Q)
    n, off = h.equations[:, :3], h.equations[:, 3]
    d = -off  # n.x <= d inside
    return (((P - c) @ n.T) / (d - n @ c)[None, :]).max(axis=1)


def convex_hull(points, max_verts=MAX_HULL_VERTS):
    """Convex hull (V, F) with outward triangles and at most max_verts vertices.

    If the exact hull has more vertices, vertices are picked greedily (always the point
    farthest outside the current hull) and the reduced hull is then scaled about its
    vertex centroid just enough that it again contains every input point.
    """
    from scipy.spatial import ConvexHull

    P = np.unique(np.round(np.asarray(points, dtype=np.float64), 12), axis=0)
    hull = ConvexHull(P)
    if len(hull.vertices) > max_verts:
        P = P[hull.vertices]
        # work in whitened coordinates (affine maps preserve hulls and containment), so the
        # simplification error is spread evenly relative to the object's size in each direction
        mu = P.mean(axis=0)
        evals, evecs = np.linalg.eigh(np.cov((P - mu).T))
        A = evecs / np.sqrt(np.maximum(evals, 1e-12 * evals.max()))[None, :]
        P_orig, P = P, (P - mu) @ A
        # start from the extreme points along 7 fixed directions (both signs)
        dirs = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1)]
        sel = set()
        for d in dirs:
            proj = P @ np.asarray(d, float)
            sel.add(int(np.argmax(proj)))
            sel.add(int(np.argmin(proj)))
        sel = sorted(sel)
        while True:
            h = ConvexHull(P[sel])
            sel = sorted(int(sel[i]) for i in h.vertices)
            # relative outside-ness: the scale about the centroid needed to contain each point
            out = _hull_scale_needed(P[sel], P)
            j = int(np.argmax(out))
            if out[j] <= 1.0 + 1e-9:
                break
            trial = sorted(set(sel) | {j})
            if len(ConvexHull(P[trial]).vertices) > max_verts:
                break
            sel = trial
        h = ConvexHull(P[sel])
        Q = P[sel][h.vertices]
        c = Q.mean(axis=0)
        # local inflation: move the vertices of every face that some point lies outside of
        # along that face's outward normal, until the reduced hull contains all points again
        for _ in range(500):
            hq = ConvexHull(Q)
            n, d = hq.equations[:, :3], -hq.equations[:, 3]
            viol = (P @ n.T - d[None, :]).max(axis=0)  # per face: how far points stick out
            if viol.max() <= 1e-10:
                break
            disp = np.zeros_like(Q)
            cnt = np.zeros(len(Q))
            for f in np.nonzero(viol > 1e-10)[0]:
                for v in hq.simplices[f]:
                    disp[v] += 1.0 * viol[f] * n[f]
                    cnt[v] += 1
            moved = cnt > 0
            Q = Q.copy()
            Q[moved] += disp[moved] / cnt[moved, None]
            Q = Q[ConvexHull(Q).vertices]
        scale = max(1.0, float(_hull_scale_needed(Q, P).max())) * (1.0 + 1e-6)  # guarantee
        P = (c + scale * (Q - c)) @ np.linalg.inv(A) + mu
        if _hull_scale_needed(P, P_orig).max() > 1.0 + 1e-9:
            raise RuntimeError("hull simplification lost coverage")
        hull = ConvexHull(P)
    Vidx = hull.vertices
    remap = -np.ones(len(P), dtype=np.int64)
    remap[Vidx] = np.arange(len(Vidx))
    V = P[Vidx]
    F = []
    for simplex, eq in zip(hull.simplices, hull.equations):
        a, b, cc = (P[i] for i in simplex)
        if np.dot(np.cross(b - a, cc - a), eq[:3]) < 0:
            simplex = simplex[[0, 2, 1]]
        F.append(remap[simplex])
    F = np.asarray(F, dtype=np.int64)
    order = np.lexsort((F[:, 2], F[:, 1], F[:, 0]))  # deterministic face order
    return V, F[order]


def _polar(V):
    return np.degrees(np.arctan2(V[:, 1], V[:, 0]))


def select_vertices(man, zmin=-np.inf, zmax=np.inf, a0=None, a1=None, rmin=0.0, eps=1e-7):
    """Vertices of `man` within a z slab (m), an angular sector [a0, a1] deg about z, r >= rmin (m)."""
    V, _ = man_to_arrays(man)
    keep = (V[:, 2] >= zmin - eps) & (V[:, 2] <= zmax + eps)
    r = np.hypot(V[:, 0], V[:, 1])
    keep &= r >= rmin - eps
    if a0 is not None:
        ang = _polar(V)
        rel = (ang - a0) % 360.0
        span = a1 - a0
        on_axis = r < eps
        keep &= on_axis | (rel <= span + 1e-6) | (rel >= 360.0 - 1e-6)
    return V[keep]


def wall_sectors(man, n_sectors, zmin, zmax, offset_deg, rmin, vertical=False):
    """Convex point sets of the wall of a body of revolution split into angular sectors.

    vertical=True (straight vertical walls): the selected vertices are also projected onto
    the planes z=zmin and z=zmax, so each set spans the full extruded annular sector.
    """
    step = 360.0 / n_sectors
    out = []
    for k in range(n_sectors):
        P = select_vertices(man, zmin, zmax, offset_deg + k * step, offset_deg + (k + 1) * step, rmin)
        if vertical:
            lo, hi = P.copy(), P.copy()
            lo[:, 2], hi[:, 2] = zmin, zmax
            P = np.vstack([P, lo, hi])
        out.append(P)
    return out


# ----------------------------------------------------------------------------- collision specs


def c_sphere(r, pos=(0, 0, 0)):
    return {"type": "sphere", "radius": r * CM, "pos": np.asarray(pos, float) * CM, "quat": QUAT_ID}


def c_box(sx, sy, sz, pos=(0, 0, 0), quat=QUAT_ID):
    return {
        "type": "box",
        "half_extents": np.asarray([sx, sy, sz], float) * CM / 2.0,
        "pos": np.asarray(pos, float) * CM,
        "quat": quat,
    }


def c_cyl(r, h, pos=(0, 0, 0), quat=QUAT_ID, kind="cylinder"):
    """Cylinder/capsule of radius r; h = full length of the straight part (cm)."""
    return {
        "type": kind,
        "radius": r * CM,
        "half_height": h * CM / 2.0,
        "pos": np.asarray(pos, float) * CM,
        "quat": quat,
    }


def c_convex(points_m):
    return {"type": "convex", "points": np.asarray(points_m, float)}


# ----------------------------------------------------------------------------- the objects


def _obj(name, split, category, visual, parts, collision, material, notes=""):
    """parts: list of (part_name, manifold, density, material) - a disjoint partition of visual."""
    return dict(
        name=name,
        split=split,
        category=category,
        visual=visual,
        parts=parts,
        collision=collision,
        material=material,
        notes=notes,
    )


def _single(name, split, category, visual, collision, material, notes=""):
    return _obj(name, split, category, visual, [("body", visual, DENSITY[material], material)],
                collision, material, notes)


def _noise_rock(seed, semi_axes_cm, subdivisions=3, amp=0.12, n_waves=6):
    import trimesh

    rng = np.random.default_rng(seed)
    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    U = np.asarray(ico.vertices, dtype=np.float64)
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    disp = np.ones(len(U))
    for _ in range(n_waves):
        w = rng.normal(size=3)
        w /= np.linalg.norm(w)
        freq = rng.uniform(0.6, 1.6)
        phase = rng.uniform(0.0, 2.0 * np.pi)
        a = amp * rng.uniform(0.5, 1.0)
        disp += a * np.sin(freq * (U @ w) * np.pi + phase)
    # a random rotation before the anisotropic scale, so the rock is not axis-symmetric noise
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w_ = q
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w_), 2 * (x * z + y * w_)],
            [2 * (x * y + z * w_), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w_)],
            [2 * (x * z - y * w_), 2 * (y * z + x * w_), 1 - 2 * (x * x + y * y)],
        ]
    )
    V = (U * disp[:, None]) @ R.T
    V = V * np.asarray(semi_axes_cm, float) * CM
    return man_from_mesh(V, np.asarray(ico.faces, dtype=np.int64))


def _banana_mesh(R=11.0, span=80.0, r_max=1.8, r_end=0.55, n_seg=24, n_ring=12, tip=0.9):
    """Tapered tube along a circular arc in the xy plane (centre of the arc at the origin)."""
    th = np.radians(np.linspace(90.0 - span / 2.0, 90.0 + span / 2.0, n_seg + 1))
    t = np.linspace(0.0, 1.0, n_seg + 1)
    radius = (r_end + (r_max - r_end) * np.sin(np.pi * t) ** 0.7) * CM
    phi = 2.0 * np.pi * np.arange(n_ring) / n_ring
    verts, rings = [], []
    for i in range(n_seg + 1):
        c = R * CM * np.array([np.cos(th[i]), np.sin(th[i]), 0.0])
        n1 = np.array([np.cos(th[i]), np.sin(th[i]), 0.0])
        n2 = np.array([0.0, 0.0, 1.0])
        ring = [c + radius[i] * (np.cos(p) * n1 + np.sin(p) * n2) for p in phi]
        rings.append(list(range(len(verts), len(verts) + n_ring)))
        verts.extend(ring)
    tang0 = np.array([np.sin(th[0]), -np.cos(th[0]), 0.0])  # pointing away from the arc
    tang1 = np.array([-np.sin(th[-1]), np.cos(th[-1]), 0.0])
    a0 = R * CM * np.array([np.cos(th[0]), np.sin(th[0]), 0.0]) + tip * CM * tang0
    a1 = R * CM * np.array([np.cos(th[-1]), np.sin(th[-1]), 0.0]) + tip * CM * tang1
    i_a0, i_a1 = len(verts), len(verts) + 1
    verts.extend([a0, a1])
    F = []
    for i in range(n_seg):
        for j in range(n_ring):
            a, b = rings[i][j], rings[i][(j + 1) % n_ring]
            c, d = rings[i + 1][j], rings[i + 1][(j + 1) % n_ring]
            F += [[a, b, d], [a, d, c]]
    for j in range(n_ring):
        F.append([i_a0, rings[0][(j + 1) % n_ring], rings[0][j]])
        F.append([i_a1, rings[-1][j], rings[-1][(j + 1) % n_ring]])
    V, F = np.asarray(verts), np.asarray(F, dtype=np.int64)
    # make the orientation outward (positive signed volume)
    tri = V[F]
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    if vol < 0:
        F = F[:, ::-1].copy()
    pieces = []
    per = n_seg // 6
    for k in range(6):
        idx = sorted({v for i in range(k * per, (k + 1) * per + 1) for v in rings[i]})
        if k == 0:
            idx.append(i_a0)
        if k == 5:
            idx.append(i_a1)
        pieces.append(V[idx])
    return V, F, pieces


def build_objects():
    """Return the 30 object specs (construction frame, metres), train first in curriculum order."""
    m3 = _m()
    objs = []

    # ------------------------------------------------------------------ train (simple -> complex)
    ball = sphere(3.25, 40)
    objs.append(_single("ball", "train", "ball", ball, [c_sphere(3.25)], "rubber",
                        "solid rubber ball, 6.5 cm"))

    cuboid = box(8.0, 6.0, 5.0)
    objs.append(_single("cuboid", "train", "cuboid", cuboid, [c_box(8.0, 6.0, 5.0)], "wood"))

    cylinder = cyl(3.0, 10.0, 48, z0=-5.0)
    objs.append(_single("cylinder", "train", "cylinder", cylinder, [c_cyl(3.0, 10.0)], "wood"))

    capsule = m3.Manifold.batch_hull([sphere(2.5, 32, (0, 0, -3.5)), sphere(2.5, 32, (0, 0, 3.5))])
    objs.append(_single("capsule", "train", "capsule", capsule,
                        [c_cyl(2.5, 7.0, kind="capsule")], "plastic"))

    cone = cyl(4.0, 10.0, 48, z0=0.0, r_top=0.0)
    objs.append(_single("cone", "train", "cone", cone, [c_convex(man_to_arrays(cone)[0])], "wood"))

    rng = np.random.default_rng(20240611)
    d = rng.normal(size=(40, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = d * rng.uniform(0.8, 1.0, size=(40, 1)) * np.array([4.5, 3.5, 3.0]) * CM
    hv, hf = convex_hull(pts)
    rock_a = man_from_mesh(hv, hf)
    objs.append(_single("rock_a", "train", "rock", rock_a, [c_convex(hv)], "stone",
                        "convex hull of 40 seeded random points on a 9x7x6 cm ellipsoid"))

    rod = cyl(0.75, 25.0, 24, z0=-12.5)
    objs.append(_single("rod", "train", "rod", rod, [c_cyl(0.75, 25.0)], "wood",
                        "thin rod, 1.5 cm x 25 cm"))

    plate = box(20.0, 14.0, 0.8)
    objs.append(_single("plate", "train", "plate", plate, [c_box(20.0, 14.0, 0.8)], "wood",
                        "thin plate 20 x 14 x 0.8 cm"))

    bottle = revolve([(0, 0), (3.5, 0), (3.5, 11.0), (1.3, 14.0), (1.3, 17.0), (0, 17.0)], 48)
    objs.append(_single(
        "bottle", "train", "bottle", bottle,
        [c_cyl(3.5, 11.0, (0, 0, 5.5)),
         c_convex(select_vertices(bottle, 11.0 * CM, 14.0 * CM)),
         c_cyl(1.3, 3.0, (0, 0, 15.5))],
        "bottle_effective", "body cylinder + shoulder cone + neck; effective density of a "
        "partly filled plastic bottle applied to the solid volume"))

    torus = m3.CrossSection.circle(1.2 * CM, 12).translate((4.0 * CM, 0.0)).revolve(32)
    objs.append(_single("torus", "train", "torus", torus,
                        [c_convex(p) for p in wall_sectors(torus, 8, -1, 1, 0.0, 0.0)], "rubber",
                        "ring R=4 cm, tube r=1.2 cm; collision = 8 sector hulls"))

    head = box(6.5, 2.8, 2.4, center=(0, 0, 22.8))  # z 21.6 .. 24.0
    handle = cyl(1.2, 23.0, 32, z0=0.0)
    hammer = head + handle
    objs.append(_obj(
        "hammer", "train", "hammer", hammer,
        [("head", head, DENSITY["steel"], "steel"),
         ("handle", handle - head, DENSITY["wood"], "wood")],
        [c_box(6.5, 2.8, 2.4, (0, 0, 22.8)), c_cyl(1.2, 23.0, (0, 0, 11.5))],
        {"head": "steel", "handle": "wood"}, "steel head on a wooden handle: COM near the head"))

    outer = cyl(4.0, 9.5, 48)
    cavity = cyl(3.6, 10.0, 48, z0=0.6)
    body = outer - cavity
    handle = (m3.CrossSection.circle(0.55 * CM, 12).translate((2.7 * CM, 0.0)).revolve(12, 180.0)
              .rotate((0.0, 0.0, -90.0)).rotate((90.0, 0.0, 0.0)).translate((3.8 * CM, 0.0, 4.9 * CM)))
    mug = body + handle
    handle_out = handle - cyl(4.0, 9.5, 48)
    objs.append(_single(
        "mug", "train", "mug", mug,
        [c_cyl(4.0, 0.6, (0, 0, 0.3))]
        + [c_convex(p) for p in wall_sectors(body, 6, 0.6 * CM, 9.5 * CM, -30.0, 3.6 * CM, True)]
        + [c_convex(man_to_arrays(handle_out)[0])],
        "ceramic", "ceramic mug (non-convex): bottom disc + 6 wall sector hulls + handle hull"))

    # ------------------------------------------------------------------ novel
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=3)
    ell_v = np.asarray(ico.vertices, float) * np.array([5.0, 3.0, 2.5]) * CM
    ellipsoid = man_from_mesh(ell_v, np.asarray(ico.faces, dtype=np.int64))
    objs.append(_single("ellipsoid", "novel", "ellipsoid", ellipsoid, [c_convex(ell_v)], "plastic",
                        "10 x 6 x 5 cm ellipsoid"))

    hexp = cyl(3.0, 9.0, 6, z0=-4.5)
    objs.append(_single("hex_prism", "novel", "hex_prism", hexp,
                        [c_convex(man_to_arrays(hexp)[0])], "wood"))

    pyr_pts = np.array([[4, 4, 0], [-4, 4, 0], [-4, -4, 0], [4, -4, 0], [0, 0, 7]], float) * CM
    pyramid = hull_points_man(pyr_pts)
    objs.append(_single("pyramid", "novel", "pyramid", pyramid, [c_convex(pyr_pts)], "wood",
                        "square pyramid, base 8 cm, height 7 cm"))

    iv = np.asarray(trimesh.creation.icosahedron().vertices, float)
    iv = iv / np.linalg.norm(iv, axis=1, keepdims=True) * 3.0 * CM
    icosa = hull_points_man(iv)
    objs.append(_single("icosahedron", "novel", "icosahedron", icosa, [c_convex(iv)], "plastic",
                        "d20-like die, circumradius 3 cm"))

    s = 4.0
    tri = np.array([[0.0, s / math.sqrt(3.0)], [-s / 2, -s / (2 * math.sqrt(3.0))],
                    [s / 2, -s / (2 * math.sqrt(3.0))]])
    tp = np.array([[x, y, z] for z in (-7.5, 7.5) for x, y in tri]) * CM
    tri_prism = hull_points_man(tp)
    objs.append(_single("tri_prism", "novel", "tri_prism", tri_prism, [c_convex(tp)], "wood",
                        "equilateral triangle side 4 cm, 15 cm long"))

    wp = np.array([[x, y, z] for y in (-2.0, 2.0) for x, z in ((0, 0), (12, 0), (0, 3))]) * CM
    wedge = hull_points_man(wp)
    objs.append(_single("wedge", "novel", "wedge", wedge, [c_convex(wp)], "rubber",
                        "door stop: right-triangle prism 12 x 3 cm, 4 cm wide"))

    R_out, R_in, th = 5.0, 2.2, 2.5
    star2d, tips, inner = [], [], []
    for k in range(10):
        a = math.radians(90.0 + 36.0 * k)
        r = R_out if k % 2 == 0 else R_in
        p = (r * math.cos(a), r * math.sin(a))
        star2d.append(p)
        (tips if k % 2 == 0 else inner).append(p)
    star = m3.Manifold.extrude(m3.CrossSection([np.asarray(star2d) * CM]), th * CM)
    star_parts = []
    for k in range(5):
        quad = [(0.0, 0.0), inner[k - 1], tips[k], inner[k]]
        star_parts.append(c_convex(np.array([[x, y, z] for z in (0.0, th) for x, y in quad]) * CM))
    objs.append(_single("star_prism", "novel", "star_prism", star, star_parts, "plastic",
                        "5-point star, R=5/2.2 cm, 2.5 cm thick; 5 kite hulls"))

    l_a = box(12.0, 3.0, 3.0, center=(6.0, 1.5, 0.0))
    l_b = box(3.0, 6.0, 3.0, center=(1.5, 6.0, 0.0))
    objs.append(_single("l_shape", "novel", "l_shape", l_a + l_b,
                        [c_box(12.0, 3.0, 3.0, (6.0, 1.5, 0.0)), c_box(3.0, 6.0, 3.0, (1.5, 6.0, 0.0))],
                        "wood", "union of two boxes, 12 x 9 x 3 cm"))

    t_a = box(12.0, 3.0, 2.5, center=(0.0, 10.5, 0.0))
    t_b = box(3.0, 9.0, 2.5, center=(0.0, 4.5, 0.0))
    objs.append(_single("t_shape", "novel", "t_shape", t_a + t_b,
                        [c_box(12.0, 3.0, 2.5, (0.0, 10.5, 0.0)), c_box(3.0, 9.0, 2.5, (0.0, 4.5, 0.0))],
                        "wood", "T of two boxes, 12 x 12 x 2.5 cm"))

    cross = box(12.0, 2.0, 2.0) + box(2.0, 12.0, 2.0) + box(2.0, 2.0, 12.0)
    objs.append(_single("cross", "novel", "cross", cross,
                        [c_box(12.0, 2.0, 2.0), c_box(2.0, 12.0, 2.0), c_box(2.0, 2.0, 12.0)], "wood",
                        "3-D cross (jack) of three orthogonal 12 x 2 x 2 cm bars"))

    dumb = (sphere(2.4, 32, (-5.0, 0, 0)) + sphere(2.4, 32, (5.0, 0, 0))
            + cyl(1.0, 10.0, 24, z0=-5.0).rotate((0.0, 90.0, 0.0)))
    objs.append(_single("dumbbell", "novel", "dumbbell", dumb,
                        [c_sphere(2.4, (-5.0, 0, 0)), c_sphere(2.4, (5.0, 0, 0)),
                         c_cyl(1.0, 10.0, (0, 0, 0), QUAT_Z_TO_X)], "rubber",
                        "two 4.8 cm balls on a 2 cm bar"))

    zc, rs = 10.5, math.hypot(3.3, 12.5 - 10.5)
    a_lo, a_hi = math.atan2(12.5 - zc, 3.3), math.acos(1.2 / rs)
    dome = [(rs * math.cos(a), zc + rs * math.sin(a)) for a in np.linspace(a_lo, a_hi, 7)]
    z_top = dome[-1][1]
    spray = revolve([(0, 0), (3.3, 0)] + dome + [(0.6, z_top), (0.6, 15.2), (0, 15.2)], 48)
    objs.append(_single(
        "spray_can", "novel", "spray_can", spray,
        [c_cyl(3.3, 12.5, (0, 0, 6.25)),
         c_convex(select_vertices(spray, 12.5 * CM, z_top * CM, rmin=1.2 * CM)),
         c_cyl(0.6, 15.2 - z_top, (0, 0, (15.2 + z_top) / 2.0))],
        "aerosol_effective", "aerosol can: body cylinder + dome + nozzle; effective density"))

    fl_body = revolve([(0, 0), (1.5, 0), (1.5, 10.5), (0, 10.5)], 32)
    fl_head = revolve([(0, 10.5), (1.5, 10.5), (2.2, 12.0), (2.2, 15.0), (0, 15.0)], 32)
    flashlight = revolve([(0, 0), (1.5, 0), (1.5, 10.5), (2.2, 12.0), (2.2, 15.0), (0, 15.0)], 32)
    objs.append(_obj(
        "flashlight", "novel", "flashlight", flashlight,
        [("body", fl_body, DENSITY["flashlight_body_effective"], "flashlight_body_effective"),
         ("head", fl_head, DENSITY["flashlight_head_effective"], "flashlight_head_effective")],
        [c_cyl(1.5, 10.5, (0, 0, 5.25)),
         c_convex(select_vertices(flashlight, 10.5 * CM, 12.0 * CM)),
         c_cyl(2.2, 3.0, (0, 0, 13.5))],
        {"body": "flashlight_body_effective", "head": "flashlight_head_effective"},
        "body tube with batteries (1400) + wider hollow head (900): off-centre COM"))

    m_head = cyl(3.0, 9.0, 32, z0=-4.5).rotate((0.0, 90.0, 0.0)).translate((0, 0, 22.5 * CM))
    m_handle = cyl(1.2, 22.5, 32, z0=0.0)
    mallet = m_head + m_handle
    objs.append(_obj(
        "mallet", "novel", "mallet", mallet,
        [("head", m_head, DENSITY["rubber"], "rubber"),
         ("handle", m_handle - m_head, DENSITY["wood"], "wood")],
        [c_cyl(3.0, 9.0, (0, 0, 22.5), QUAT_Z_TO_X), c_cyl(1.2, 22.5, (0, 0, 11.25))],
        {"head": "rubber", "handle": "wood"}, "rubber cylindrical head on a wooden handle"))

    bv, bf, bpieces = _banana_mesh()
    banana = man_from_mesh(bv, bf)
    objs.append(_single("banana", "novel", "banana", banana, [c_convex(p) for p in bpieces],
                        "plastic", "tapered tube along an 80 deg arc of radius 11 cm; 6 hulls"))

    pan_body = cyl(7.0, 3.0, 48) - cyl(6.6, 3.0, 48, z0=0.4)
    pan_handle = box(11.0, 2.2, 1.0, center=(12.3, 0.0, 2.1))
    pan = pan_body + pan_handle
    objs.append(_obj(
        "frying_pan", "novel", "pan", pan,
        [("pan", pan_body, DENSITY["aluminium"], "aluminium"),
         ("handle", pan_handle - pan_body, DENSITY["wood"], "wood")],
        [c_cyl(7.0, 0.4, (0, 0, 0.2))]
        + [c_convex(p) for p in wall_sectors(pan_body, 6, 0.4 * CM, 3.0 * CM, -30.0, 6.6 * CM, True)]
        + [c_box(11.0, 2.2, 1.0, (12.3, 0.0, 2.1))],
        {"pan": "aluminium", "handle": "wood"},
        "14 cm aluminium pan (thin wall) + wooden handle: disc + 6 wall hulls + handle box"))

    rock_b = _noise_rock(7, (6.0, 4.0, 0.8))
    objs.append(_single("rock_b", "novel", "rock", rock_b, [c_convex(man_to_arrays(rock_b)[0])],
                        "stone", "flat slab rock (noise-displaced icosphere, seed 7)"))
    rock_c = _noise_rock(11, (6.0, 1.9, 1.7))
    objs.append(_single("rock_c", "novel", "rock", rock_c, [c_convex(man_to_arrays(rock_c)[0])],
                        "stone", "elongated rock (noise-displaced icosphere, seed 11)"))
    return objs


# ----------------------------------------------------------------------------- writing


def obj_text(V, F, comment):
    lines = [f"# {comment}", "# generated by assets/make_objects.py (units: m)"]
    lines += ["v " + " ".join(_fmt_coord(x) for x in v) for v in V]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    return "\n".join(lines) + "\n"


def parse_obj(text):
    V, F = [], []
    for line in text.splitlines():
        if line.startswith("v "):
            V.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            F.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    return np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)


def mass_props(V, F, density):
    """(mass, com, inertia about com) of a closed, outward-oriented triangle mesh (trimesh)."""
    import trimesh

    mp = trimesh.Trimesh(vertices=V, faces=F, process=False).mass_properties
    vol = float(mp["volume"])
    return density * vol, np.asarray(mp["center_mass"], float), density * np.asarray(mp["inertia"], float), vol


def combine_mass_props(items):
    """items: list of (mass, com, inertia_about_own_com) -> combined (mass, com, inertia)."""
    M = sum(m for m, _, _ in items)
    com = sum(m * c for m, c, _ in items) / M
    I = np.zeros((3, 3))
    for m, c, Ii in items:
        d = c - com
        I += Ii + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    return M, com, I


class _Writer:
    def __init__(self, out_dir: Path):
        self.out = out_dir
        self.written = set()

    def write(self, rel: str, text: str):
        p = self.out / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        data = text.encode("utf-8")
        if not p.exists() or p.read_bytes() != data:
            p.write_bytes(data)
        self.written.add(p.resolve())

    def remove_stale(self):
        for sub in ("meshes", "meshes/parts", "collision"):
            d = self.out / sub
            if d.is_dir():
                for f in sorted(d.glob("*.obj")):
                    if f.resolve() not in self.written:
                        f.unlink()


def _finalize(spec, writer: _Writer):
    name = spec["name"]
    V, F = man_to_arrays(spec["visual"])
    if len(F) > MAX_VISUAL_FACES:
        raise RuntimeError(f"{name}: visual mesh has {len(F)} faces > {MAX_VISUAL_FACES}")
    center = 0.5 * (V.min(axis=0) + V.max(axis=0))

    vis_rel = f"meshes/{name}.obj"
    text = obj_text(V - center, F, f"{name}: visual mesh")
    writer.write(vis_rel, text)
    Vr, Fr = parse_obj(text)  # exactly what the file holds
    _, _, _, vol_visual = mass_props(Vr, Fr, 1.0)

    # mass properties, per material part
    items, part_entries, vol_parts = [], [], 0.0
    multi = len(spec["parts"]) > 1
    for pname, pman, dens, mat in spec["parts"]:
        if multi:
            PV, PF = man_to_arrays(pman)
            ptext = obj_text(PV - center, PF, f"{name}: material part '{pname}' ({mat})")
            prel = f"meshes/parts/{name}_{pname}.obj"
            writer.write(prel, ptext)
            PV, PF = parse_obj(ptext)
            part_entries.append({"name": pname, "mesh": prel, "density": _r6(dens), "material": mat})
        else:
            PV, PF = Vr, Fr
        m, c, I, v = mass_props(PV, PF, dens)
        if v <= 0:
            raise RuntimeError(f"{name}/{pname}: non-positive volume")
        vol_parts += v
        items.append((m, c, I))
    if abs(vol_parts - vol_visual) > 1e-4 * vol_visual:
        raise RuntimeError(f"{name}: parts volume {vol_parts} != visual volume {vol_visual}")
    mass, com, inertia = combine_mass_props(items)
    inertia = 0.5 * (inertia + inertia.T)

    # collision parts
    coll, k = [], 0
    if not 1 <= len(spec["collision"]) <= MAX_PARTS:
        raise RuntimeError(f"{name}: {len(spec['collision'])} collision parts")
    for part in spec["collision"]:
        if part["type"] == "convex":
            HV, HF = convex_hull(part["points"] - center)
            rel = f"collision/{name}_{k}.obj"
            writer.write(rel, obj_text(HV, HF, f"{name}: convex collision part {k}"))
            k += 1
            coll.append({"type": "convex", "mesh": rel, "pos": [0.0, 0.0, 0.0], "quat": [0.0, 0.0, 0.0, 1.0]})
        else:
            e = {"type": part["type"], "pos": _r6v(np.asarray(part["pos"]) - center, 1e-9),
                 "quat": _r6v(part["quat"])}
            if part["type"] == "box":
                e["half_extents"] = _r6v(part["half_extents"])
            else:
                e["radius"] = _r6(part["radius"])
            if part["type"] in ("capsule", "cylinder"):
                e["half_height"] = _r6(part["half_height"])
            coll.append(e)

    half = 0.5 * (Vr.max(axis=0) - Vr.min(axis=0))
    scale_I = float(np.trace(inertia))
    entry = {
        "name": name,
        "split": spec["split"],
        "category": spec["category"],
        "visual_mesh": vis_rel,
        "collision": coll,
        "mass": _r6(mass),
        "com": _r6v(com, 1e-9),
        "inertia": [_r6v(row, 1e-9 * scale_I) for row in inertia],
        "bbox": _r6v(half),
        "volume": _r6(vol_visual),
        "max_extent": _r6(2.0 * half.max()),
        "material": spec["material"],
        "notes": spec["notes"],
    }
    if multi:
        entry["density"] = {p["name"]: p["density"] for p in part_entries}
        entry["material_parts"] = part_entries
    else:
        entry["density"] = _r6(spec["parts"][0][2])
    return entry


def generate(out_dir) -> dict:
    """Build the library into out_dir (created if needed); returns the manifest dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writer = _Writer(out)
    objects = [_finalize(spec, writer) for spec in build_objects()]
    objects = [o for o in objects if o["split"] == "train"] + [o for o in objects if o["split"] == "novel"]
    manifest = {
        "objects": objects,
        "frame": FRAME_SENTENCE,
        "units": "SI",
        "quat_order": "xyzw",
        "primitive_axis": "capsule and cylinder axes are the part's local +Z; capsule half_height excludes the caps",
        "densities_kg_m3": {k: _r6(v) for k, v in sorted(DENSITY.items())},
        "generator": "assets/make_objects.py",
    }
    writer.write("manifest.json", json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    writer.remove_stale()
    return manifest


# ----------------------------------------------------------------------------- validation


def _fail(obj, field, msg):
    raise ValueError(f"manifest object {obj!r}: field {field!r}: {msg}")


def _is_num(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _vec(obj, field, v, n):
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(_is_num(x) for x in v):
        _fail(obj, field, f"expected a list of {n} finite numbers, got {v!r}")
    return [float(x) for x in v]


def load_manifest(path) -> dict:
    """Load and validate a manifest.json (path to the file, or to the folder holding it).

    Mesh paths are relative to the manifest's own folder.  Returns the parsed dict with, in
    addition, "root" (absolute folder of the manifest), and absolute paths added next to
    every relative one: "visual_mesh_path" per object, "mesh_path" per convex collision part
    and per material part.  Raises ValueError naming the object and field on bad input.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "manifest.json"
    if not p.is_file():
        raise ValueError(f"manifest not found: {p}")
    root = p.parent.resolve()
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"manifest {p}: cannot parse JSON: {e}") from e
    if not isinstance(data, dict) or not isinstance(data.get("objects"), list) or not data["objects"]:
        raise ValueError(f"manifest {p}: top level must be an object with a non-empty 'objects' list")

    def _file(obj, field, rel):
        if not isinstance(rel, str) or not rel:
            _fail(obj, field, f"expected a relative path string, got {rel!r}")
        f = (root / rel).resolve()
        if not f.is_file():
            _fail(obj, field, f"file does not exist: {f}")
        return str(f)

    required = ("name", "split", "category", "visual_mesh", "collision", "mass", "com", "inertia",
                "bbox", "density", "volume", "max_extent")
    names = set()
    for i, o in enumerate(data["objects"]):
        if not isinstance(o, dict):
            raise ValueError(f"manifest {p}: objects[{i}] is not an object")
        nm = o.get("name", f"objects[{i}]")
        for key in required:
            if key not in o:
                _fail(nm, key, "missing")
        if not isinstance(o["name"], str) or not o["name"]:
            _fail(nm, "name", "must be a non-empty string")
        if o["name"] in names:
            _fail(nm, "name", "duplicate name")
        names.add(o["name"])
        if o["split"] not in SPLITS:
            _fail(nm, "split", f"must be one of {SPLITS}, got {o['split']!r}")
        if not isinstance(o["category"], str) or not o["category"]:
            _fail(nm, "category", "must be a non-empty string")
        o["visual_mesh_path"] = _file(nm, "visual_mesh", o["visual_mesh"])
        for key in ("mass", "volume", "max_extent"):
            if not _is_num(o[key]) or o[key] <= 0:
                _fail(nm, key, f"must be a positive number, got {o[key]!r}")
        _vec(nm, "com", o["com"], 3)
        bb = _vec(nm, "bbox", o["bbox"], 3)
        if min(bb) <= 0:
            _fail(nm, "bbox", "half extents must be positive")
        I = o["inertia"]
        if not isinstance(I, list) or len(I) != 3:
            _fail(nm, "inertia", "expected a 3x3 list")
        I = np.array([_vec(nm, "inertia", row, 3) for row in I])
        if np.abs(I - I.T).max() > 1e-6 * max(np.abs(I).max(), 1e-30):
            _fail(nm, "inertia", "not symmetric")
        ev = np.linalg.eigvalsh(I)
        if ev.min() <= 0:
            _fail(nm, "inertia", f"not positive definite (eigenvalues {ev.tolist()})")
        dens = o["density"]
        if isinstance(dens, dict):
            if not dens or not all(_is_num(v) and v > 0 for v in dens.values()):
                _fail(nm, "density", "per-part densities must be positive numbers")
        elif not _is_num(dens) or dens <= 0:
            _fail(nm, "density", f"must be a positive number or a dict of them, got {dens!r}")
        for j, mp in enumerate(o.get("material_parts", []) or []):
            fld = f"material_parts[{j}]"
            if not isinstance(mp, dict) or not isinstance(mp.get("name"), str):
                _fail(nm, fld, "must be an object with a 'name'")
            if not _is_num(mp.get("density")) or mp["density"] <= 0:
                _fail(nm, fld + ".density", "must be a positive number")
            mp["mesh_path"] = _file(nm, fld + ".mesh", mp.get("mesh"))
        coll = o["collision"]
        if not isinstance(coll, list) or not 1 <= len(coll) <= MAX_PARTS:
            _fail(nm, "collision", f"must be a list of 1..{MAX_PARTS} parts")
        for j, c in enumerate(coll):
            fld = f"collision[{j}]"
            if not isinstance(c, dict) or c.get("type") not in PRIMITIVE_TYPES:
                _fail(nm, fld + ".type", f"must be one of {PRIMITIVE_TYPES}")
            _vec(nm, fld + ".pos", c.get("pos"), 3)
            q = _vec(nm, fld + ".quat", c.get("quat"), 4)
            if abs(math.sqrt(sum(x * x for x in q)) - 1.0) > 1e-4:
                _fail(nm, fld + ".quat", f"must be a unit quaternion (x, y, z, w), got {q}")
            t = c["type"]
            if t in ("sphere", "capsule", "cylinder"):
                if not _is_num(c.get("radius")) or c["radius"] <= 0:
                    _fail(nm, fld + ".radius", "must be a positive number")
            if t in ("capsule", "cylinder"):
                hh = c.get("half_height")
                if not _is_num(hh) or hh < 0 or (t == "cylinder" and hh == 0):
                    _fail(nm, fld + ".half_height", "must be a positive number")
            if t == "box":
                he = _vec(nm, fld + ".half_extents", c.get("half_extents"), 3)
                if min(he) <= 0:
                    _fail(nm, fld + ".half_extents", "must be positive")
            if t == "convex":
                c["mesh_path"] = _file(nm, fld + ".mesh", c.get("mesh"))
    data["root"] = str(root)
    return data


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "objects"),
                    help="output folder (default: assets/objects next to this script)")
    args = ap.parse_args(argv)
    manifest = generate(args.out)
    load_manifest(Path(args.out) / "manifest.json")
    print(f"{'name':<12} {'split':<6} {'category':<12} {'extent_cm':>9} {'mass_g':>8} {'parts':>5}")
    for o in manifest["objects"]:
        print(f"{o['name']:<12} {o['split']:<6} {o['category']:<12} {100 * o['max_extent']:9.1f} "
              f"{1000 * o['mass']:8.1f} {len(o['collision']):5d}")
    print(f"wrote {len(manifest['objects'])} objects to {os.path.abspath(args.out)}")


if __name__ == "__main__":
    main()
