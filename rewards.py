"""Reward terms for the catch task: every term of the source paper's Table I.

What this file is
-----------------
One pure-torch function per reward term of Table I, plus :func:`compute`, which
scales and sums them.  ``env.py`` gathers per-world tensors (leading world
dimension ``N``) and calls these functions once per control step.  Everything
here is batched over worlds (no Python loop over worlds, no ``.item()`` or other
host synchronisation), runs on CPU and CUDA, and works in float32.

Sign convention
---------------
Every term function returns the *raw, unscaled* measure, in the unit its
docstring names (a distance in m, a count, a cosine, ...), usually a
non-negative "amount" of the thing.  Whether it is a bonus or a penalty is
decided *only* by its scale in :data:`REWARD_SCALES`: a negative scale makes the
term a penalty.  E.g. ``obj_palm_dist`` returns a distance >= 0 and its scale
-2.0 turns it into a penalty; ``alive`` returns 1 and its scale +1.0 is a bonus.

Adding a term
-------------
1. Write ``def my_term(...) -> Tensor`` returning a raw ``(N,)`` float tensor,
   with a docstring saying what it measures and in which unit.
2. Add ``"my_term": scale`` to :data:`REWARD_SCALES` (the sign goes here), or, for
   a term that is not the paper's, its name to :data:`EXTRA_TERMS` and a
   ``my_term_scale`` field (default 0: off) to ``env.CatchEnvCfg``.
3. Have the environment put ``terms["my_term"] = my_term(...)`` into the dict
   it passes to :func:`compute`.  :func:`compute` refuses a dict whose keys are
   not exactly the keys of the scale table, so a forgotten or misspelt term
   fails loudly instead of silently contributing 0.
4. Add a test with a hand-made configuration of known value to
   ``tests/test_rewards.py``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

# Table I of the source paper.  Raw term * scale = reward contribution.
REWARD_SCALES: dict[str, float] = {
    "alive": 1.0,
    "episode_length": 3.0,
    "torques": -1e-8,
    "palm_to_obj_perp": 1.0,
    "action_rate": -2e-6,
    "outer_hand_contact": -0.25,
    "fingertip_palm_norm": 1.0,
    "force_closure": 0.2,
    "fingertip_obj_dist": -1.0,
    "obj_palm_dist": -2.0,
}

# Terms of ours, not in Table I: absent from the reward unless the environment's config gives them a non-zero scale
# (CatchEnvCfg.<name>_scale), so the default reward stays the paper's.  compute(terms, scales) takes the merged table.
EXTRA_TERMS: tuple[str, ...] = ("palm_faces_approach",)

_EPS = 1e-9
_MASKED = -1e30  # score of an inactive primitive: never the max unless no contact is active


# --------------------------------------------------------------------------
# Simple terms
# --------------------------------------------------------------------------


def alive(active: Tensor) -> Tensor:
    """1 per control step for every world whose episode is still running.

    active: (N,) bool.  Returns (N,) float32, unitless (1 or 0).
    """
    return active.to(torch.float32)


def episode_length(step: Tensor, max_steps: int | float | Tensor) -> Tensor:
    """Fraction of the episode survived so far, ``step / max_steps`` in [0, 1].

    Grows during the episode, so it rewards staying alive into the hold phase.
    step: (N,) int or float control-step counter; max_steps: scalar or (N,).
    Returns (N,) float32, unitless.
    """
    step = step.to(torch.float32)
    if isinstance(max_steps, Tensor):
        max_steps = max_steps.to(torch.float32).clamp_min(1.0)
    else:
        max_steps = max(float(max_steps), 1.0)
    return (step / max_steps).clamp(0.0, 1.0)


def torques(joint_torque: Tensor) -> Tensor:
    """Sum of squared applied joint torques.

    joint_torque: (N, J) in N·m.  Returns (N,) in N²·m².
    """
    return joint_torque.to(torch.float32).square().sum(dim=-1)


def action_rate(action: Tensor, prev_action: Tensor) -> Tensor:
    """Sum of squared change of the action between two control steps.

    action, prev_action: (N, A) in the policy's action units.
    Returns (N,) in (action units)².
    """
    return (action.to(torch.float32) - prev_action.to(torch.float32)).square().sum(dim=-1)


def palm_to_obj_perp(palm_pos: Tensor, palm_normal: Tensor, obj_pos: Tensor) -> Tensor:
    """Cosine between the palm normal and the palm -> object direction, in [-1, 1].

    palm_normal is the unit vector out of the palm's inner face.  1 when the
    object lies straight in front of the palm (on the palm's perpendicular),
    0 when it is beside the palm, -1 when it is behind the palm.  Safe at zero
    distance: an object exactly at the palm centre gives 0 (no direction).
    palm_pos, palm_normal, obj_pos: (N, 3), positions in m.
    Returns (N,) float32, unitless.
    """
    d = obj_pos - palm_pos
    n = palm_normal / palm_normal.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    dist = d.norm(dim=-1)
    cos = (d * n).sum(dim=-1) / dist.clamp_min(1e-6)
    return torch.where(dist > 1e-6, cos, torch.zeros_like(cos)).clamp(-1.0, 1.0)


def palm_faces_approach(palm_pos: Tensor, palm_normal: Tensor, obj_pos: Tensor, obj_vel: Tensor, palm_vel: Tensor,
                        radius: float = 0.3, min_speed: float = 0.5) -> Tensor:
    """How head-on the object flies into the palm as it arrives: cosine between the object's velocity relative to
    the palm and the into-the-palm direction (-palm_normal), weighted by nearness, in [-1, 1].

    Not in Table I (our addition, off by default).  palm_to_obj_perp rewards the palm pointing at where the object
    *is*; a lob falling onto the hand is above the palm but moving down, and the teacher's catches arrive a median
    19 deg off the palm normal against 49-53 deg for its slips and ricochets (results/teacher_s7_train_cpu).  The
    weight ramps linearly from 0 at ``radius`` m from the palm centre to 1 at the centre, and is 0 while the
    relative speed is under ``min_speed`` m/s (a held or resting object has no approach direction).
    palm_pos, palm_normal, obj_pos: (N, 3), positions in m; obj_vel, palm_vel: (N, 3) in m/s.
    Returns (N,) float32, unitless.
    """
    rel_vel = obj_vel - palm_vel
    speed = rel_vel.norm(dim=-1)
    n = palm_normal / palm_normal.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    into_palm = -(rel_vel * n).sum(dim=-1) / speed.clamp_min(1e-6)
    near = (1.0 - (obj_pos - palm_pos).norm(dim=-1) / radius).clamp(0.0, 1.0)
    return torch.where(speed > min_speed, into_palm.clamp(-1.0, 1.0) * near, torch.zeros_like(speed))


def outer_hand_contact(outer_contact_force: Tensor, threshold: float = 0.05) -> Tensor:
    """Number of "outer hand" bodies touching the object.

    outer_contact_force: (N, K, 3) world-frame contact force on each of the K
    outer-hand bodies/shapes (back of the palm, outer sides of the fingers, the
    arm links) from the object, in N.  A body counts as touching when
    |f| > threshold (N).  Returns (N,) float32: a count in [0, K].
    """
    return (outer_contact_force.norm(dim=-1) > threshold).sum(dim=-1).to(torch.float32)


def fingertip_palm_norm(
    fingertip_pos: Tensor,
    palm_pos: Tensor,
    obj_palm_dist: Tensor,
    open_dist: float | Tensor,
    grasp_radius: float | Tensor,
) -> Tensor:
    """Hand closure once the object is in the hand, in [0, 1].

    Where obj_palm_dist < grasp_radius:
    ``1 - mean_k(|fingertip_k - palm| / open_dist)`` clipped to [0, 1]
    (1 = fingertips at the palm centre, 0 = fingertips at least open_dist away
    on average, i.e. hand open); elsewhere 0, so closing an empty hand pays
    nothing.
    fingertip_pos: (N, F, 3) (F = 4: index, middle, ring, thumb) in m;
    palm_pos: (N, 3) in m; obj_palm_dist: (N,) in m (the raw palm-object
    distance, not the clipped penalty); open_dist, grasp_radius: scalars or (N,)
    in m.  Returns (N,) float32, unitless.
    """
    d = (fingertip_pos - palm_pos.unsqueeze(-2)).norm(dim=-1)  # (N, F)
    open_dist = _per_world(open_dist, 1)
    open_dist = open_dist.clamp_min(_EPS) if isinstance(open_dist, Tensor) else max(open_dist, _EPS)
    closure = (1.0 - (d / open_dist).mean(dim=-1)).clamp(0.0, 1.0)
    return torch.where(obj_palm_dist < grasp_radius, closure, torch.zeros_like(closure))


def fingertip_obj_dist(fingertip_pos: Tensor, obj_pos: Tensor, clip: float = 1.0) -> Tensor:
    """Mean fingertip-to-object-centre distance, in m, clipped at ``clip`` m.

    fingertip_pos: (N, F, 3), obj_pos: (N, 3), in m.  Returns (N,) in m.
    """
    d = (fingertip_pos - obj_pos.unsqueeze(-2)).norm(dim=-1).mean(dim=-1)
    return d.clamp(max=clip)


def obj_palm_dist(palm_pos: Tensor, obj_pos: Tensor, clip: float = 1.0) -> Tensor:
    """Distance from the palm centre to the object's centre, in m, clipped at ``clip``.

    palm_pos, obj_pos: (N, 3) in m.  Returns (N,) in m.
    """
    return (obj_pos - palm_pos).norm(dim=-1).clamp(max=clip)


# --------------------------------------------------------------------------
# Force closure (Ferrari–Canny epsilon, batched)
# --------------------------------------------------------------------------

_DIR_CACHE: dict[tuple[int, str], Tensor] = {}


def wrench_directions(num_dirs: int, device: torch.device | str = "cpu") -> Tensor:
    """Fixed, deterministic set of ``num_dirs`` unit directions in R^6, (D, 6) float32.

    The first 12 are the ±coordinate axes; the rest are antipodal pairs
    ``+s_1, -s_1, +s_2, -s_2, ...`` of a scrambled Sobol sequence (seed 0)
    mapped to the Gaussian by the inverse CDF and normalised, which is
    quasi-uniform on the sphere S^5.  The set for D is a prefix of the set for
    any larger D, so the support-function bound is monotone non-increasing in
    D.  Built once per (D, device) and cached.
    """
    if num_dirs < 12:
        raise ValueError(f"num_dirs must be >= 12 (the ±axes), got {num_dirs}")
    key = (int(num_dirs), str(torch.device(device)))
    dirs = _DIR_CACHE.get(key)
    if dirs is None:
        eye = torch.eye(6, dtype=torch.float64)
        axes = torch.stack([eye, -eye], dim=1).reshape(12, 6)
        n_pairs = (num_dirs - 12 + 1) // 2
        if n_pairs > 0:
            sobol = torch.quasirandom.SobolEngine(6, scramble=True, seed=0)
            q = sobol.draw(n_pairs, dtype=torch.float64).clamp(1e-6, 1.0 - 1e-6)
            g = math.sqrt(2.0) * torch.erfinv(2.0 * q - 1.0)
            g = g / g.norm(dim=-1, keepdim=True)
            pairs = torch.stack([g, -g], dim=1).reshape(2 * n_pairs, 6)
            dirs = torch.cat([axes, pairs], dim=0)[:num_dirs]
        else:
            dirs = axes[:num_dirs]
        dirs = dirs.to(device=device, dtype=torch.float32).contiguous()
        _DIR_CACHE[key] = dirs
    return dirs


def _per_world(x: float | Tensor, extra_dims: int) -> float | Tensor:
    """A per-world parameter, scalar or (N,), made broadcastable against (N, ...).

    Python numbers stay Python floats and 0-d tensors stay 0-d (both broadcast
    as scalars, so no host->device copy is ever made); (N,) tensors get
    ``extra_dims`` trailing singleton dimensions.
    """
    if not isinstance(x, Tensor):
        return float(x)
    x = x.to(torch.float32)
    return x if x.dim() == 0 else x.reshape(x.shape[0], *([1] * extra_dims))


def contact_wrenches(
    contact_pos: Tensor,
    contact_normal: Tensor,
    obj_center: Tensor,
    mu: float | Tensor,
    torsional_mu: float | Tensor,
    char_length: float | Tensor,
    num_edges: int = 8,
) -> Tensor:
    """Primitive contact wrenches, (N, K, num_edges + 2, 6), unit normal force.

    For contact k at p with inward unit normal n and tangents t1, t2:
    * friction-cone edges  f_j = n + mu (cos a_j t1 + sin a_j t2),
      w_j = [f_j ; (p - c) x f_j / L],  a_j = 2 pi j / num_edges;
    * soft-finger torsional wrenches  w_± = [n ; ((p - c) x n ± torsional_mu n) / L],
      i.e. the unit normal push together with the largest torsional friction
      moment torsional_mu * f_n about the normal that the soft pad can carry.
    c = obj_center, L = char_length (torques / L are commensurate with forces).
    The torsional primitives carry the normal force because a pad can only
    twist while it pushes (|m_n| <= torsional_mu f_n); a pure-torque primitive
    [0 ; ±torsional_mu n / L] would let a contact resist torque with no normal
    force at all.  The polygonal cone is inscribed in the circular one, so the
    linearisation is conservative (by cos(pi / num_edges) in friction).
    Inputs as in :func:`force_closure`; the unit is that of the normal force
    (force rows) and normal force x char_length (torque rows).
    """
    n_w, k = contact_pos.shape[:2]
    dtype = contact_pos.dtype
    n = contact_normal / contact_normal.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    # Tangent basis: cross with the world axis least aligned with n.
    eye3 = torch.eye(3, dtype=dtype, device=n.device)
    ex, ey = eye3[0].expand_as(n), eye3[1].expand_as(n)
    a = torch.where(n[..., :1].abs() < 0.9, ex, ey)
    t1 = torch.linalg.cross(a, n)
    t1 = t1 / t1.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    t2 = torch.linalg.cross(n, t1)

    mu = _per_world(mu, 3)
    tmu = _per_world(torsional_mu, 2)
    length = _per_world(char_length, 3)
    inv_l = 1.0 / (length.clamp_min(_EPS) if isinstance(length, Tensor) else max(length, _EPS))

    ang = torch.arange(num_edges, dtype=dtype, device=n.device) * (2.0 * math.pi / num_edges)
    cs = torch.stack([torch.cos(ang), torch.sin(ang)], dim=-1)  # (m, 2)
    tang = cs[:, 0, None] * t1.unsqueeze(-2) + cs[:, 1, None] * t2.unsqueeze(-2)  # (N,K,m,3)
    f_edges = n.unsqueeze(-2) + mu * tang  # (N,K,m,3)
    f_tors = n.unsqueeze(-2).expand(n_w, k, 2, 3)  # (N,K,2,3)
    f = torch.cat([f_edges, f_tors], dim=-2)  # (N,K,m+2,3)

    r = (contact_pos - obj_center.unsqueeze(-2)).unsqueeze(-2)  # (N,K,1,3)
    tau = torch.linalg.cross(r.expand_as(f), f)
    sign = (1.0 - 2.0 * torch.arange(2, dtype=dtype, device=n.device)).view(1, 1, 2, 1)  # +1, -1
    tors = sign * (tmu * n).unsqueeze(-2)  # (N,K,2,3)
    tau = tau + torch.cat([torch.zeros_like(f_edges), tors], dim=-2)
    return torch.cat([f, tau * inv_l], dim=-1)




def _smallest_eigvec(w: Tensor, mask: Tensor) -> Tensor:
    """Unit eigenvector of the smallest eigenvalue of M = sum_i w_i w_i^T, (N, 6).

    Inverse iteration by repeated squaring of (M + delta I)^-1 in float64
    (torch.linalg.eigh would synchronise CUDA with the host; solve_ex does
    not).  If the active wrenches span only a subspace, the result lies in its
    orthogonal complement, so h(±v) = 0 exactly (up to rounding).
    """
    n_w = w.shape[0]
    wm = torch.where(mask.unsqueeze(-1), w, torch.zeros_like(w)).to(torch.float64)
    m2 = wm.transpose(1, 2) @ wm  # (N, 6, 6)
    eye = torch.eye(6, dtype=torch.float64, device=w.device)
    tr = m2.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(1e-12).view(n_w, 1, 1)
    a = torch.linalg.solve_ex(m2 / tr + 1e-7 * eye, eye.expand(n_w, 6, 6))[0]
    for _ in range(6):  # a <- a^64
        a = a / a.abs().amax(dim=(-2, -1), keepdim=True).clamp_min(1e-300)
        a = a @ a
    cols = a.transpose(1, 2)  # rows = columns of a
    j = cols.norm(dim=-1).argmax(dim=-1)  # (N,)
    v = torch.gather(cols, 1, j.view(n_w, 1, 1).expand(n_w, 1, 6)).squeeze(1)
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    return torch.nan_to_num(v, nan=0.0).to(w.dtype)


def _polish_step(w7: Tensor, u: Tensor, h_u: Tensor) -> tuple[Tensor, Tensor]:
    """One active-set step of min_{|u|=1} max_i w_i . u from directions u (N,S,6).

    Takes the k = 1..6 wrenches most aligned with u (a_0 first) and, by one
    Gram-Schmidt pass over a_j - a_0, the point y_k of their affine hull
    nearest the origin for every k at once.  It tries both u = +y_k/|y_k|
    (inside case: the hyperplane through a facet is nearest the origin along
    the facet's outward normal) and u = -y_k/|y_k| (outside case: -x*/|x*|
    for the hull point x* nearest the origin is the best separating direction,
    with h = -|x*| < 0).  Keeps the best of these 12 candidates and u.  Every
    candidate is a unit vector evaluated exactly, so the result stays a valid
    upper bound of eps.
    """
    n_w, ns = u.shape[:2]
    s = _scores(w7, u)  # (N,S,P)
    rows = []
    for _ in range(6):  # top-6 by repeated argmax (much cheaper than topk here)
        j = s.argmax(dim=-1, keepdim=True)  # (N,S,1)
        rows.append(j)
        s = s.scatter(-1, j, float("-inf"))
    top = torch.cat(rows, dim=-1)  # (N,S,6), most aligned first
    w = w7[..., :6]
    wa = torch.gather(w.unsqueeze(1).expand(n_w, ns, -1, 6), 2, top.unsqueeze(-1).expand(n_w, ns, 6, 6))
    a0 = wa[:, :, 0]
    scale = a0.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    y = a0
    ys = [y]
    qs: list[Tensor] = []
    for j in range(1, 6):
        b = wa[:, :, j] - a0
        for _ in range(2):  # "twice is enough" re-orthogonalisation
            for q in qs:
                b = b - (b * q).sum(-1, keepdim=True) * q
        nb = b.norm(dim=-1, keepdim=True)
        q = torch.where(nb > 1e-5 * scale, b / nb.clamp_min(1e-30), torch.zeros_like(b))
        qs.append(q)
        y = y - (y * q).sum(-1, keepdim=True) * q
        ys.append(y)
    y = torch.stack(ys, dim=2)  # (N,S,6 k-values,6)
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-30)
    cand = torch.cat([y, -y], dim=2)  # (N,S,12,6)
    h_c = _scores(w7, cand.reshape(n_w, ns * 12, 6)).amax(dim=-1).view(n_w, ns, 12)
    h_best, j = h_c.min(dim=-1)
    u_best = torch.gather(cand, 2, j.view(n_w, ns, 1, 1).expand(n_w, ns, 1, 6)).squeeze(2)
    better = h_best < h_u
    return torch.where(better.unsqueeze(-1), u_best, u), torch.where(better, h_best, h_u)


def _scores(w7: Tensor, u: Tensor) -> Tensor:
    """w_i . u for per-world directions u (N,S,6): (N,S,P); inactive -> -1e30.

    w7 is (N,P,7): the wrench and, in the last slot, 0 for an active primitive
    and -1e30 for an inactive one, so the mask is folded into the product.
    """
    u7 = torch.cat([u, torch.ones_like(u[..., :1])], dim=-1)
    return torch.einsum("npc,nsc->nsp", w7, u7)


def force_closure(
    contact_pos: Tensor,
    contact_normal: Tensor,
    contact_active: Tensor,
    obj_center: Tensor,
    mu: float | Tensor,
    torsional_mu: float | Tensor,
    char_length: float | Tensor,
    num_edges: int = 8,
    num_dirs: int = 512,
    refine_iters: int = 20,
    refine_starts: int = 8,
    polish_iters: int = 4,
    tol: float = 1e-5,
    dir_chunk: int = 128,
) -> Tensor:
    """Grasp quality: Ferrari–Canny epsilon of the hand–object contacts, (N,) float32, unitless.

    Inputs (up to K contacts per world, e.g. one per hand link):
    contact_pos (N,K,3) world m; contact_normal (N,K,3) unit normals pointing
    INTO the object (the direction the hand pushes); contact_active (N,K) bool;
    obj_center (N,3) m; mu: Coulomb friction coefficient, scalar or (N,);
    torsional_mu: soft-finger torsional friction in m (largest moment about
    the normal per unit normal force; 0 = hard point contacts), scalar or
    (N,); char_length: scalar or (N,) in m (e.g. the object's radius or half
    its largest extent), dividing torques so they are commensurate with forces.

    Wrench set.  Each active contact contributes ``num_edges`` edges of its
    linearised friction cone plus two soft-finger torsional wrenches, all for
    a unit normal force (see :func:`contact_wrenches`): P = K (num_edges + 2)
    primitives w_i in R^6.  Inactive contacts are masked out (score -1e30 in
    every max), so they never contribute, whatever garbage they hold.

    Metric.  With H = conv{w_i}, the (L1) Ferrari–Canny metric is the radius
    of the largest ball about the origin inside H:
    ``eps = min_{|u|=1} h(u)``,  ``h(u) = max_i w_i . u``  (support function of
    H).  The origin is in the interior of H (force closure) iff eps > 0.
    Returned: max(eps, 0), with values <= ``tol`` reported as 0.

    Knobs: num_edges (m, friction-cone edges per contact), num_dirs (D, >= 12),
    refine_starts / refine_iters / polish_iters (local search below; all 0
    gives the plain support-function sweep), tol (values at or below it count
    as 0, absorbing float32 rounding in degenerate cases), dir_chunk
    (directions per product, bounds memory).

    Why sampled directions approximate it, and how well.  For ANY unit u,
    h(u) >= eps (the ball of radius eps is inside H, so H reaches at least eps
    along u).  Hence min over a finite direction set is an UPPER bound of
    eps, and adding directions can only lower (tighten) it.  The fixed set
    (:func:`wrench_directions`, D = ``num_dirs``: the ±axes plus a Sobol
    quasi-uniform set on S^5) for D is a prefix of the set for any larger D,
    so this sampled bound is monotone non-increasing in D.  In 6-D it is loose:
    D = 512 directions leave gaps of roughly 25-35 degrees on S^5.  On the
    tripod test grasp (exact 0.2945, Qhull) the sampled bound is 0.423 / 0.382
    / 0.351 for D = 64 / 512 / 2048; on random grasps its median is ~2x the
    exact value, and it called ~18% of the non-closure grasps positive.  Worse,
    a thin (lower-dimensional) hull is missed by every fixed direction: hard
    point contacts of a two-finger pinch along an oblique axis (eps = 0, no
    torque about the axis) score 0.277 / 0.150 / 0.091 for D = 512 / 4096 /
    32768 -- more than the soft pinch's true 0.157.  So on top of the sweep:
    (1) per world, the ± eigenvector of the smallest eigenvalue of
    sum_i w_i w_i^T is tried: if the wrenches span only a subspace (hard
    pinch, frictionless contacts, ...), it is normal to it and h = 0 exactly,
    whatever the orientation;  (2) from the ``refine_starts`` best directions,
    ``refine_iters`` steps of projected gradient descent on a log-sum-exp
    smoothing of h over the sphere;  (3) ``polish_iters`` active-set steps
    (:func:`_polish_step`) that jump to the exact facet normal / nearest-face
    direction spanned by the 1..6 most active wrenches.  Every direction tried
    is a unit vector whose h is evaluated exactly, so the result is still an
    upper bound of eps -- but the refinement starts depend on D, so the
    refined value is not strictly monotone in D.  Tightness on the tests:
    soft pinch 0.1568 (exact 0.1568), tripod 0.3008 / 0.2759 soft / hard
    (exact 0.2945 / 0.2759), hard pinch, cap, single contact, frictionless
    pinch: 0 (exact 0).  On 1500 random sphere grasps (2-6 contacts, noisy
    normals, mu 0.2-1) compared with Qhull, with the defaults: never below
    the exact value, no false negatives, median relative error 0.6 %, 90th
    percentile ~18 %, and 7 of 925 non-closure grasps reported positive (all
    marginal: the origin lies < 0.04 outside H, reported eps < 0.05).  More
    work tightens it (refine_iters=30, polish_iters=6: median < 0.1 %, p90
    ~10 %, 4 false positives); less loosens it (10 / 4 starts / 2: median 7 %,
    p90 ~47 %, 22 false positives).

    Cost.  The sweep is one (N, P, 7) @ (7, D) product per chunk of
    ``dir_chunk`` directions (memory N*P*dir_chunk floats; the 7th column
    carries the mask) with a max over P and a min over D: with N = 4096,
    K = 17, m = 8, D = 512 that is ~2.5 GFLOP and ~1.4 GB of products
    streamed through the max.  The refinement adds, per GD iteration, two
    (N, S, P) x 6 products (S = refine_starts) plus softmax/elementwise work,
    and per polish step the scores of 12 S candidate directions.  Measured on
    one H100, N = 4096, K = 17 (20 % of slots active), eager / inside a CUDA
    graph: sweep only (refine_iters=0, polish_iters=0) 2.5 / 1.8 ms;
    (20 GD, 8 starts, 3 polish) 17.7 / 9.3 ms; (30, 8, 6) 27.7 / 14.3 ms;
    (10, 4, 2) 11.3 / 5.0 ms.  Eager time is mostly kernel-launch overhead,
    so capture the reward computation in a CUDA graph, or lower the knobs.
    No host synchronisation (no .item(), no eigh: solves use solve_ex;
    checked with torch.cuda.set_sync_debug_mode("error")), except that the
    first call per (D, device) uploads the cached direction set.  CPU and
    CUDA agree on the closure decision; eps itself may differ by ~1e-2 in
    rare worlds where the local search takes a different path.  Inputs are
    cast to float32.
    """
    n_w, k = contact_pos.shape[:2]
    device = contact_pos.device
    if k == 0:
        return torch.zeros(n_w, dtype=torch.float32, device=device)
    contact_pos = contact_pos.to(torch.float32)
    obj_center = obj_center.to(torch.float32)
    active = contact_active.to(torch.bool)
    # Sanitise inactive rows so garbage (NaN/zero normals) cannot leak anywhere.
    safe_n = torch.zeros_like(contact_pos)
    safe_n[..., 2] = 1.0
    normal = torch.where(active.unsqueeze(-1), contact_normal.to(torch.float32), safe_n)
    pos = torch.where(active.unsqueeze(-1), contact_pos, obj_center.unsqueeze(-2).expand_as(contact_pos))

    w = contact_wrenches(pos, normal, obj_center, mu, torsional_mu, char_length, num_edges)
    per = w.shape[-2]
    w = w.reshape(n_w, k * per, 6)  # (N, P, 6)
    mask = active.unsqueeze(-1).expand(n_w, k, per).reshape(n_w, k * per)  # (N, P)
    bias = torch.where(mask, 0.0, _MASKED).unsqueeze(-1)
    w7 = torch.cat([w, bias], dim=-1)  # (N, P, 7): mask folded into every product

    # 1) Fixed direction sweep, chunked over directions.
    dirs = wrench_directions(num_dirs, device)
    dirs7 = torch.cat([dirs, torch.ones_like(dirs[:, :1])], dim=-1)
    h_all = []
    for c0 in range(0, num_dirs, dir_chunk):
        h_all.append((w7 @ dirs7[c0 : c0 + dir_chunk].T).amax(dim=1))  # (N, C)
    h_dirs = torch.cat(h_all, dim=1)  # (N, D)
    best_h = h_dirs.amin(dim=1)

    # 2) Data-dependent direction: ± the (near-)null eigenvector of sum_i w_i w_i^T.
    v = _smallest_eigvec(w, mask)  # (N, 6)
    u_null = torch.stack([v, -v], dim=1)  # (N, 2, 6)
    h_null = _scores(w7, u_null).amax(dim=-1)
    best_h = torch.minimum(best_h, h_null.amin(dim=1))

    # 3) Local refinement from the best directions found so far.
    cand_h = torch.cat([h_dirs, h_null], dim=1)  # (N, D+2)
    ns = min(refine_starts, cand_h.shape[1])
    if ns > 0 and (refine_iters > 0 or polish_iters > 0):
        h_u, idx = cand_h.topk(ns, dim=1, largest=False)  # (N, S)
        all_u = torch.cat([dirs.unsqueeze(0).expand(n_w, -1, -1), u_null], dim=1)
        u_best = torch.gather(all_u, 1, idx.unsqueeze(-1).expand(n_w, ns, 6))
        # 3a) Projected gradient descent on a log-sum-exp-smoothed h.
        if refine_iters > 0:
            scale = torch.where(mask, w.norm(dim=-1), 0.0).amax(dim=1).clamp_min(1e-6).view(n_w, 1, 1)
            u = u_best
            for it in range(refine_iters + 1):
                s = _scores(w7, u)  # (N, S, P)
                h = s.amax(dim=-1)
                better = h < h_u
                u_best = torch.where(better.unsqueeze(-1), u, u_best)
                h_u = torch.where(better, h, h_u)
                if it == refine_iters:
                    break
                frac = it / max(refine_iters - 1, 1)
                temp = scale * (0.05 * (0.002 / 0.05) ** frac)  # 5% -> 0.2% of max |w|
                step = 0.3 * (0.02 / 0.3) ** frac  # radians, annealed
                p = torch.softmax(s / temp, dim=-1)  # masked entries get weight 0
                g = torch.einsum("nsp,npc->nsc", p, w)  # gradient of the smoothed h
                g = g - (g * u).sum(-1, keepdim=True) * u  # tangent to the sphere
                u = u - step * g / g.norm(dim=-1, keepdim=True).clamp_min(1e-12)
                u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        # 3b) Active-set polish (exact once the right facet / nearest face is found).
        for _ in range(polish_iters):
            u_best, h_u = _polish_step(w7, u_best, h_u)
        best_h = torch.minimum(best_h, h_u.amin(dim=-1))

    eps = torch.where(best_h > tol, best_h, 0.0)  # also 0 for worlds without contacts
    return torch.nan_to_num(eps, nan=0.0, posinf=0.0, neginf=0.0)


# --------------------------------------------------------------------------
# Total
# --------------------------------------------------------------------------


def compute(terms: dict[str, Tensor], scales: dict[str, float] | None = None) -> tuple[Tensor, dict[str, Tensor]]:
    """Scale every raw term by its scale and sum.

    terms: exactly the keys of ``scales`` (default REWARD_SCALES; the env passes REWARD_SCALES plus the
    EXTRA_TERMS its config switches on), each an (N,) tensor of raw values.
    Returns (total (N,), scaled {name: (N,)}).  Raises KeyError naming any
    unknown or missing term, ValueError if the shapes disagree.
    """
    scales = REWARD_SCALES if scales is None else scales
    unknown = sorted(set(terms) - set(scales))
    missing = sorted(set(scales) - set(terms))
    if unknown or missing:
        raise KeyError(f"reward terms: unknown {unknown}, missing {missing}")
    shapes = {name: tuple(t.shape) for name, t in terms.items()}
    if len(set(shapes.values())) != 1 or len(next(iter(shapes.values()))) != 1:
        raise ValueError(f"reward terms must all be (N,) tensors of the same N, got {shapes}")
    scaled = {name: terms[name].to(torch.float32) * scale for name, scale in scales.items()}
    total = torch.stack(list(scaled.values()), dim=0).sum(dim=0)
    return total, scaled
