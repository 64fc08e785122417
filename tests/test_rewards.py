"""Tests for rewards.py: hand-made configurations of known value (CPU, fast)."""

import math
import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import rewards as R  # noqa: E402

R_OBJ = 0.03  # sphere radius, m
MU = 0.5
SOFT = 0.005  # torsional friction, m


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    """These tensors are tiny: intra-op threads only add contention (3x slower on a busy box)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------


def sphere_contacts(angles_deg, r=R_OBJ, center=(0.0, 0.0, 0.0)):
    """Contacts on a sphere at (polar, azimuth) degrees; normals point into the object."""
    pts = []
    for th, ph in angles_deg:
        th, ph = math.radians(th), math.radians(ph)
        pts.append([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)])
    d = torch.tensor(pts, dtype=torch.float32).reshape(-1, 3)
    c = torch.tensor(center, dtype=torch.float32)
    return (c + r * d)[None], (-d)[None], torch.ones(1, d.shape[0], dtype=torch.bool), c[None]


def fc(pos, nrm, act, c, mu=MU, tmu=SOFT, L=R_OBJ, **kw):
    out = R.force_closure(pos, nrm, act, c, mu, tmu, L, **kw)
    assert out.shape == (pos.shape[0],) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    return out


def exact_eps(pos, nrm, act, c, mu=MU, tmu=SOFT, L=R_OBJ):
    """Exact Ferrari–Canny eps of the same linearised wrench set, via Qhull (world 0)."""
    spatial = pytest.importorskip("scipy.spatial")
    w = R.contact_wrenches(pos, nrm, c, mu, tmu, L)[0][act[0]].reshape(-1, 6).double().numpy()
    try:
        hull = spatial.ConvexHull(w)
    except Exception:  # lower-dimensional hull: origin not in the interior
        return 0.0
    return max(0.0, float((-hull.equations[:, -1]).min()))


PINCH = [(90, 0), (90, 180)]  # two opposing fingertips on the x axis
TRIPOD = [(90, 0), (90, 120), (90, 240)]  # three fingertips at 120 deg on the equator
CAP = [(0, 0), (25, 0), (25, 120), (25, 240)]  # all within a 30 deg cap (half-angle)


def pad(pos, nrm, act, k):
    """Pad to k contacts with inactive garbage (incl. NaN) that must be ignored."""
    n, k0 = act.shape
    g = torch.Generator().manual_seed(123)
    gp = torch.randn(n, k - k0, 3, generator=g)
    gn = torch.randn(n, k - k0, 3, generator=g)
    gp[:, ::3] = float("nan")
    gn[:, 1::3] = 0.0
    return (
        torch.cat([pos, gp], 1),
        torch.cat([nrm, gn], 1),
        torch.cat([act, torch.zeros(n, k - k0, dtype=torch.bool)], 1),
    )


# --------------------------------------------------------------------------
# force closure
# --------------------------------------------------------------------------


def test_fc_soft_pinch_positive_and_tight():
    cfg = sphere_contacts(PINCH)
    eps = fc(*cfg)
    ex = exact_eps(*cfg)
    assert eps.item() > 0.1
    assert ex <= eps.item() <= ex * 1.02 + 1e-5


def test_fc_hard_pinch_zero():
    # Hard point contacts: no torque about the common axis -> not force closure.
    cfg = sphere_contacts(PINCH)
    assert fc(*cfg, tmu=0.0).item() == 0.0
    assert exact_eps(*cfg, tmu=0.0) == 0.0


def test_fc_hard_pinch_oblique_axis_zero():
    # The same pinch along an axis no fixed direction is aligned with.
    a = torch.tensor([1.0, 2.0, 3.0]) / math.sqrt(14.0)
    pos = torch.stack([R_OBJ * a, -R_OBJ * a])[None]
    nrm = torch.stack([-a, a])[None]
    act = torch.ones(1, 2, dtype=torch.bool)
    c = torch.zeros(1, 3)
    assert fc(pos, nrm, act, c, tmu=0.0).item() == 0.0
    assert fc(pos, nrm, act, c, tmu=SOFT).item() > 0.1


@pytest.mark.parametrize("tmu", [0.0, SOFT])
def test_fc_tripod_positive(tmu):
    cfg = sphere_contacts(TRIPOD)
    eps = fc(*cfg, tmu=tmu).item()
    ex = exact_eps(*cfg, tmu=tmu)
    assert eps > 0.2
    assert ex <= eps <= ex * 1.05 + 1e-5


def test_fc_single_contact_zero():
    assert fc(*sphere_contacts([(90, 0)])).item() == 0.0


def test_fc_no_contacts_zero():
    pos, nrm, act, c = sphere_contacts(PINCH)
    assert fc(pos, nrm, torch.zeros_like(act), c).item() == 0.0
    # K = 0 contact slots at all
    e = R.force_closure(torch.zeros(3, 0, 3), torch.zeros(3, 0, 3), torch.zeros(3, 0, dtype=torch.bool),
                        torch.zeros(3, 3), MU, SOFT, R_OBJ)
    assert e.shape == (3,) and (e == 0).all()


def test_fc_one_sided_cap_zero():
    cfg = sphere_contacts(CAP)
    assert fc(*cfg).item() == 0.0
    assert fc(*cfg, mu=1.0).item() == 0.0


def test_fc_frictionless_pinch_zero():
    cfg = sphere_contacts(PINCH)
    assert fc(*cfg, mu=0.0).item() == 0.0
    assert fc(*cfg, mu=0.0, tmu=0.0).item() == 0.0


def test_fc_batch_no_cross_world_leakage_and_inactive_ignored():
    configs = [sphere_contacts(PINCH), sphere_contacts(TRIPOD), sphere_contacts([(90, 0)]),
               sphere_contacts(CAP), sphere_contacts(TRIPOD + [(0, 0)])]
    mus = [MU, 0.8, MU, MU, 0.3]
    alone = torch.cat([fc(*cfg, mu=m) for cfg, m in zip(configs, mus)])
    k = 17
    pos, nrm, act = zip(*[pad(p, n, a, k) for p, n, a, _ in configs])
    pos, nrm, act = torch.cat(pos), torch.cat(nrm), torch.cat(act)
    c = torch.cat([cfg[3] for cfg in configs])
    # a world with no active contacts in the middle of the batch
    pos = torch.cat([pos, pos[:1]])
    nrm = torch.cat([nrm, nrm[:1]])
    act = torch.cat([act, torch.zeros(1, k, dtype=torch.bool)])
    c = torch.cat([c, c[:1]])
    mu = torch.tensor(mus + [MU])
    batched = fc(pos, nrm, act, c, mu=mu)
    assert batched[-1].item() == 0.0
    torch.testing.assert_close(batched[:-1], alone, atol=1e-6, rtol=1e-5)
    assert alone[0] > 0 and alone[1] > 0 and alone[2] == 0 and alone[3] == 0 and alone[4] > 0
    # per-world mu matters: same tripod with a different mu gives a different eps
    assert alone[1] > fc(*configs[1], mu=MU)


def test_fc_translation_invariant():
    for angles in (PINCH, TRIPOD, CAP):
        e0 = fc(*sphere_contacts(angles))
        e1 = fc(*sphere_contacts(angles, center=(0.7, -1.3, 0.45)))
        torch.testing.assert_close(e1, e0, atol=2e-4, rtol=1e-3)


def test_fc_more_directions_never_increase_bound():
    cfg = sphere_contacts(TRIPOD)
    raw = dict(refine_iters=0, polish_iters=0)
    e = {d: fc(*cfg, num_dirs=d, **raw).item() for d in (64, 128, 512, 2048)}
    assert e[64] >= e[128] >= e[512] >= e[2048] > 0
    ex = exact_eps(*cfg)
    assert e[2048] >= ex  # the sampled bound stays above the exact value ...
    refined = fc(*cfg).item()
    assert ex <= refined <= e[512]  # ... and refinement only tightens it


def test_fc_upper_bound_and_classification_on_random_grasps():
    spatial = pytest.importorskip("scipy.spatial")
    g = torch.Generator().manual_seed(7)
    n, k = 150, 5
    d = torch.randn(n, k, 3, generator=g)
    d = d / d.norm(dim=-1, keepdim=True)
    pos = R_OBJ * d
    nrm = -d + 0.2 * torch.randn(n, k, 3, generator=g)
    nrm = nrm / nrm.norm(dim=-1, keepdim=True)
    act = torch.arange(k)[None] < torch.randint(2, k + 1, (n,), generator=g)[:, None]
    mu = 0.2 + 0.8 * torch.rand(n, generator=g)
    c = torch.zeros(n, 3)
    eps = fc(pos, nrm, act, c, mu=mu)
    w = R.contact_wrenches(pos, nrm, c, mu, SOFT, R_OBJ)
    exact = []
    for i in range(n):
        try:
            hull = spatial.ConvexHull(w[i][act[i]].reshape(-1, 6).double().numpy())
            exact.append(max(0.0, float((-hull.equations[:, -1]).min())))
        except Exception:
            exact.append(0.0)
    exact = torch.tensor(exact, dtype=torch.float32)
    assert (eps >= exact - 1e-5).all()  # upper bound
    assert (eps[exact > 1e-3] > 0).all()  # no false negatives
    false_pos = ((eps > 0) & (exact == 0)).sum().item()
    assert false_pos <= 0.05 * (exact == 0).sum().item()
    closed = exact > 1e-2
    rel = (eps[closed] - exact[closed]) / exact[closed]
    assert rel.median() < 0.02


def test_fc_scalar_or_per_world_params():
    pos, nrm, act, c = sphere_contacts(TRIPOD)
    pos, nrm, act, c = (x.expand(3, *x.shape[1:]) for x in (pos, nrm, act, c))
    e_scalar = fc(pos, nrm, act, c, mu=MU, L=R_OBJ)
    e_world = fc(pos, nrm, act, c, mu=torch.full((3,), MU), L=torch.full((3,), R_OBJ))
    torch.testing.assert_close(e_scalar, e_world)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_fc_cuda_matches_cpu_without_host_sync():
    configs = [sphere_contacts(PINCH), sphere_contacts(TRIPOD), sphere_contacts(CAP)]
    pos, nrm, act = zip(*[pad(p, n, a, 6) for p, n, a, _ in configs])
    pos, nrm, act = torch.cat(pos), torch.cat(nrm), torch.cat(act)
    c = torch.cat([cfg[3] for cfg in configs])
    cpu = R.force_closure(pos, nrm, act, c, MU, SOFT, R_OBJ)
    args = [x.cuda() for x in (pos, nrm, act, c)]
    R.force_closure(*args, MU, SOFT, R_OBJ)  # warm-up: builds the cached direction set
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        gpu = R.force_closure(*args, torch.full((3,), MU, device="cuda"), SOFT, R_OBJ)
        hard = R.force_closure(*args, MU, 0.0, R_OBJ)
    finally:
        torch.cuda.set_sync_debug_mode(0)
    torch.testing.assert_close(gpu.cpu(), cpu, atol=1e-4, rtol=1e-3)
    assert hard[0].item() == 0.0


# --------------------------------------------------------------------------
# distances / alignment
# --------------------------------------------------------------------------


def palm_frame():
    palm = torch.tensor([[0.1, -0.2, 0.5]])
    normal = torch.tensor([[0.0, 0.6, 0.8]])
    return palm, normal


def test_obj_at_palm_centre():
    palm, normal = palm_frame()
    assert R.obj_palm_dist(palm, palm.clone()).item() == pytest.approx(0.0, abs=1e-7)
    perp = R.palm_to_obj_perp(palm, normal, palm.clone())
    assert torch.isfinite(perp).all() and perp.item() == 0.0


def test_obj_in_front_and_behind_palm():
    palm, normal = palm_frame()
    front = palm + 0.3 * normal
    assert R.obj_palm_dist(palm, front).item() == pytest.approx(0.3, abs=1e-6)
    assert R.palm_to_obj_perp(palm, normal, front).item() == pytest.approx(1.0, abs=1e-6)
    behind = palm - 0.3 * normal
    assert R.palm_to_obj_perp(palm, normal, behind).item() == pytest.approx(-1.0, abs=1e-6)
    side = palm + 0.3 * torch.tensor([[1.0, 0.0, 0.0]])
    assert R.palm_to_obj_perp(palm, normal, side).item() == pytest.approx(0.0, abs=1e-6)
    far = palm + 5.0 * normal
    assert R.obj_palm_dist(palm, far).item() == pytest.approx(1.0)
    assert R.obj_palm_dist(palm, far, clip=2.0).item() == pytest.approx(2.0)


def test_fingertip_obj_dist():
    obj = torch.zeros(1, 3)
    tips = torch.tensor([[[0.1, 0, 0], [0, 0.2, 0], [0, 0, 0.3], [0, 0, -0.4]]])
    assert R.fingertip_obj_dist(tips, obj).item() == pytest.approx(0.25)
    assert R.fingertip_obj_dist(tips * 10, obj).item() == pytest.approx(1.0)


def test_fingertip_palm_norm_gating():
    palm = torch.zeros(3, 3)
    dirs = torch.eye(3)[[0, 1, 2, 0]]  # 4 fingertips, unit directions
    open_dist, radius = 0.1, 0.06
    tips = torch.stack([0.0 * dirs, 0.05 * dirs, 0.05 * dirs])  # closed / half / half
    dist = torch.tensor([0.02, 0.02, 0.2])  # in hand / in hand / far away
    out = R.fingertip_palm_norm(tips, palm, dist, open_dist, radius)
    torch.testing.assert_close(out, torch.tensor([1.0, 0.5, 0.0]))
    # fully open hand (beyond open_dist) is clipped to 0, never negative
    out = R.fingertip_palm_norm(0.3 * dirs[None], palm[:1], dist[:1], open_dist, radius)
    assert out.item() == 0.0


# --------------------------------------------------------------------------
# simple penalties / bonuses
# --------------------------------------------------------------------------


def test_outer_hand_contact_counts():
    f = torch.zeros(2, 5, 3)
    f[0, 0] = torch.tensor([0.0, 0.0, 0.01])  # below threshold
    f[0, 1] = torch.tensor([0.1, 0.0, 0.0])
    f[0, 4] = torch.tensor([-3.0, 4.0, 0.0])
    f[1, 2] = torch.tensor([0.0, 0.04, 0.04])  # |f| = 0.057 > 0.05
    torch.testing.assert_close(R.outer_hand_contact(f), torch.tensor([2.0, 1.0]))
    torch.testing.assert_close(R.outer_hand_contact(f, threshold=1.0), torch.tensor([1.0, 0.0]))


def test_action_rate_and_torques():
    a = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    b = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    torch.testing.assert_close(R.action_rate(a, b), torch.tensor([13.0, 0.0]))
    tau = torch.tensor([[3.0, -4.0], [1.0, 1.0]])
    torch.testing.assert_close(R.torques(tau), torch.tensor([25.0, 2.0]))


def test_alive_and_episode_length():
    torch.testing.assert_close(R.alive(torch.tensor([True, False])), torch.tensor([1.0, 0.0]))
    step = torch.tensor([0, 50, 100, 150])
    torch.testing.assert_close(R.episode_length(step, 100), torch.tensor([0.0, 0.5, 1.0, 1.0]))


def test_palm_faces_approach_of_known_configurations():
    """Palm at the origin facing +x; objects 0.15 m in front (half-way in the 0.3 m ramp) unless said otherwise."""
    palm = torch.zeros(6, 3)
    normal = torch.tensor([[2.0, 0.0, 0.0]]).expand(6, 3)  # not unit: the term normalises it
    obj = torch.tensor([[0.15, 0, 0], [0.15, 0, 0], [0.15, 0, 0], [0.15, 0, 0], [0.45, 0, 0], [0.15, 0, 0]])
    obj_vel = torch.tensor([[-4.0, 0, 0],  # head-on into the palm
                            [0, 0, -4.0],  # falling past it, 90 deg off
                            [4.0, 0, 0],  # flying away
                            [-0.3, 0, 0],  # too slow to have an approach direction (held, resting)
                            [-4.0, 0, 0],  # head-on, but beyond the radius
                            [-4.0, 0, -4.0]])  # 45 deg off, with the palm moving to meet it: head-on relative
    palm_vel = torch.zeros(6, 3)
    palm_vel[5] = torch.tensor([0.0, 0.0, -4.0])
    value = R.palm_faces_approach(palm, normal, obj, obj_vel, palm_vel, radius=0.3)
    torch.testing.assert_close(value, torch.tensor([0.5, 0.0, -0.5, 0.0, 0.0, 0.5]))
    palm_vel[5] = 0.0  # the palm still: 45 deg off -> cos 45 x 0.5
    value = R.palm_faces_approach(palm, normal, obj, obj_vel, palm_vel, radius=0.3)
    assert value[5].item() == pytest.approx(0.5 * math.cos(math.pi / 4), abs=1e-6)


# --------------------------------------------------------------------------
# compute()
# --------------------------------------------------------------------------


def all_terms(n=3):
    return {name: torch.arange(n, dtype=torch.float32) + i for i, name in enumerate(R.REWARD_SCALES)}


def test_compute_scales_and_sums():
    terms = all_terms()
    total, scaled = R.compute(terms)
    expect = sum(R.REWARD_SCALES[k] * v for k, v in terms.items())
    torch.testing.assert_close(total, expect)
    assert set(scaled) == set(R.REWARD_SCALES)
    torch.testing.assert_close(scaled["obj_palm_dist"], -2.0 * terms["obj_palm_dist"])


def test_compute_takes_a_table_with_the_extra_terms():
    terms = all_terms()
    with pytest.raises(KeyError, match="palm_faces_approach"):  # not Table I's: refused by the default table
        R.compute({**terms, "palm_faces_approach": torch.ones(3)})
    scales = {**R.REWARD_SCALES, "palm_faces_approach": 0.5}
    total, scaled = R.compute({**terms, "palm_faces_approach": torch.ones(3)}, scales)
    torch.testing.assert_close(total, R.compute(terms)[0] + 0.5)
    assert set(scaled) == set(scales)


def test_compute_missing_or_unknown_term_raises():
    terms = all_terms()
    del terms["force_closure"]
    with pytest.raises(KeyError, match="force_closure"):
        R.compute(terms)
    terms = all_terms()
    terms["bogus"] = torch.zeros(3)
    with pytest.raises(KeyError, match="bogus"):
        R.compute(terms)
    terms = all_terms()
    terms["alive"] = torch.zeros(4)
    with pytest.raises(ValueError):
        R.compute(terms)
