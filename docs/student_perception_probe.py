"""Can the student's network locate the thrown object from its depth images at all? A supervised probe on the CPU.

Run from the repository root (2 CPU cores: recording took 128 s for 600 steps of 32 worlds, 442 s for 1200 steps of 64
and 622 s for 1200 steps of 96, then --train-minutes of training; on a GPU, docs/gpu_session.sh PROBE_MIN; results in
docs/benchmarks.md, "Where the committed student fails", "More data for the probe" and "The object is in the
frames"):
    python docs/student_perception_probe.py [--student checkpoints/student.pt] [--teacher checkpoints/teacher.pt]
        [--worlds 32] [--steps 600] [--train-minutes 10] [--encoder conv|spatial_softmax] [--recording FILE.pt]
        [--blind] [--per-frame] [--depth-input nearness|depth] [--max-steps N]
        [--probes conv blind frame frame_keypoints spatial_softmax]   # several in turn on one recording

Records depth + proprio sequences of the worlds with the teacher acting (so the hand moves as in a catch), in the
committed student's camera set-up (size, aim, range, noise, latency: its saved env config), with the truth the
committed student's aux head was trained on (object minus palm, noise-free, undelayed; --target observed: as the
policy observes it, as old as the frames, StudentCfg.aux_target's default now). Then trains a fresh StudentPolicy
network on the aux loss alone (no imitation), truncated BPTT over 16-step chunks of the first worlds, and reports the
RMS error on the held-out worlds by distance band, next to the committed student's aux head on the same held-out steps
and the spread of the truth (the error of guessing each band's mean). If the fresh network, trained on perception
alone, locates the object far better than the committed student, the student's depth input is not the limit: its
training is.

--blind is the control: the fresh net sees every depth pixel at the far value (an empty scene), so all it can learn
from is proprioception (the teacher's arm reacting to the throw) and time. A depth-fed net that does no better than
the blind one has learnt nothing from the images.

--per-frame asks the simpler question under it: can one delayed 64x64 frame show where the object was when it was taken?
A memoryless net (the same encoder, no proprioception, a linear read-out) is trained frame by frame on the object's
position (robot base frame) at the frame's own time, so there is no extrapolation over the latency and no sequence to
overfit: tens of thousands of frames rather than a few hundred throws. Next to it, an oracle that reads the image at
the object's projected pixel shows what the frames carry.

The fresh nets read --depth-input (default: StudentNetCfg's, nearness); the committed student reads what it was trained
on (depth).
"""
import argparse
import dataclasses
import os
import sys
import time
import traceback

import torch
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
wp.config.enable_backward = False

from env import CatchEnv  # noqa: E402
from evaluate import EvalArgs, load_student, load_teacher, make_env_cfg, seed_everything  # noqa: E402
import scene  # noqa: E402
from models import DepthProprioEncoder, StudentNetCfg, StudentPolicy  # noqa: E402
from student_aux_diagnosis import distance_bands  # noqa: E402  (docs/, this script's own folder)
from train_student import StudentCfg, aux_square_error, masked_square_error  # noqa: E402

SEQ_LEN = StudentCfg.seq_len  # steps per TBPTT chunk, as the student trains
# --probes: the fresh nets docs/gpu_session.sh's probe stage trains in turn (its PROBE_ENCODERS), by name
PROBES = {
    "conv": dict(encoder="conv", blind=False, per_frame=False),  # the strided CNN on the sequence
    "blind": dict(encoder="conv", blind=True, per_frame=False),  # the control: empty images
    "frame": dict(encoder="conv", blind=False, per_frame=True),  # memoryless, single frames
    "frame_keypoints": dict(encoder="spatial_softmax", blind=False, per_frame=True),
    "spatial_softmax": dict(encoder="spatial_softmax", blind=False, per_frame=False),  # keypoints on the sequence
}


@torch.no_grad()
def record(env, teacher, steps: int) -> dict:
    obs = env.reset()
    starts = torch.ones(env.num_envs, dtype=torch.bool, device=obs["proprio"].device)
    rec = {k: [] for k in ("depth", "proprio", "target", "starts", "flying", "obj_pos", "waiting", "latency")}
    for _ in range(steps):
        rec["depth"].append(obs["depth"].half())
        rec["proprio"].append(obs["proprio"])
        rec["target"].append(env.obs_field(obs["critic"], "obj_minus_palm"))
        rec["starts"].append(starts)
        # for --per-frame: where the object is now (robot base frame, noise-free; its planned start while waiting),
        # and how many steps old this observation's depth frame is
        rec["obj_pos"].append(env.obs_field(obs["critic"], "obj_pos"))
        rec["waiting"].append(env.waiting.clone())
        rec["latency"].append(env.obs_latency.clone())
        obs, _, done, info = env.step(teacher(obs, env, starts))
        rec["flying"].append(~info["waiting"])
        starts = done.clone()
    return {k: torch.stack(v) for k, v in rec.items()}  # (T, N, ...)


@torch.no_grad()
def aux_estimates(net: StudentPolicy, rec: dict, worlds: slice, blind: bool = False, image_aux: bool = False):
    """The aux head's estimate at every recorded step of the given worlds, run as one sequence from zero state, and the
    image head's with image_aux (else None)."""
    depth = as_seen(rec["depth"][:, worlds], net.cfg.depth_far, blind)
    proprio, starts = rec["proprio"][:, worlds], rec["starts"][:, worlds]
    h = net.initial_hidden(depth.shape[1])
    _, aux, *image = net.sequence({"depth": depth, "proprio": proprio}, h, starts, image_aux=image_aux)
    return aux[..., :3], (image[0] if image_aux else None)


def as_seen(depth: torch.Tensor, far_m: float, blind: bool) -> torch.Tensor:
    """Recorded depth (m, half) as the fresh net sees it: as float, or with --blind every pixel at the far value, the
    image of an empty scene."""
    return torch.full(depth.shape, far_m, device=depth.device) if blind else depth.float()


def report(name: str, est: torch.Tensor, rec: dict, worlds: slice) -> None:
    truth = rec["target"][:, worlds]
    cells = [f"{float((est[sel] - truth[sel]).square().sum(-1).mean().sqrt()):.3f}"
             for _, sel in distance_bands(truth.norm(dim=-1), rec["flying"][:, worlds])]
    print(f"{name:<44}" + "".join(f"{c:>12}" for c in cells))


def observed_target(rec: dict) -> torch.Tensor:
    """The aux truth as the policy observations show it: at each step, the object minus the palm `latency` steps
    earlier, when the depth frame and proprio of that step were taken (the env's ring buffer, without its noise; the
    first steps of the recording, which have no past, take its first step's, as the env's history is filled at
    reset). (T, N, 3) m."""
    T, N = rec["starts"].shape
    taken = (torch.arange(T, device=rec["latency"].device).unsqueeze(1) - rec["latency"]).clamp_min(0)
    world = torch.arange(N, device=taken.device).expand(T, N)
    return rec["target"][taken, world]


CAMERA_DIST_BANDS_M = (0.0, 1.0, 1.5, 2.0, 2.5, 4.0)  # the object's distance from the camera, for --per-frame


def frame_labels(rec: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For every recorded step, where the object was when its (delayed) depth frame was taken, and whether that is
    known: the frame is `latency` steps old, from this episode, and the object was in flight then. -> its position
    (T, N, 3) m, robot base frame; its distance from the palm then (T, N) m; known (T, N) bool. Kept in `rec`, so that
    the probes sharing one recording (--probes) label it once."""
    if "frame_labels" in rec:
        return rec["frame_labels"]
    T, N = rec["starts"].shape
    ep_step = torch.zeros(T, N, dtype=torch.long, device=rec["starts"].device)
    for t in range(1, T):
        ep_step[t] = torch.where(rec["starts"][t], 0, ep_step[t - 1] + 1)
    taken = torch.arange(T, device=ep_step.device).unsqueeze(1) - rec["latency"]  # (T, N): step the frame was taken
    valid = (ep_step >= rec["latency"]) & (taken >= 0)
    taken = taken.clamp_min(0)
    world = torch.arange(N, device=ep_step.device).expand(T, N)
    valid &= ~rec["waiting"][taken, world]
    rec["frame_labels"] = rec["obj_pos"][taken, world], rec["target"][taken, world].norm(dim=-1), valid
    return rec["frame_labels"]


def pixel_readout(depth: torch.Tensor, pos: torch.Tensor, env_cfg, tol_m: float = 0.1):
    """Where the camera projects the object's centre, what each frame reads there. seen: the nearest return of the 3x3
    pixels around that pixel is within tol_m of the centre's depth (False when it projects outside the image or beyond
    the far clip, or something nearer hides it). readout: that pixel's centre back-projected at that nearest depth, the
    position an estimator told which pixel to look at would give. depth (M, 1, H, W) m, pos (M, 3) robot base frame
    -> seen (M,) bool, readout (M, 3) m."""
    cam_pos = torch.tensor(scene.CAMERA_POS, device=pos.device)
    cam = scene.look_at(scene.CAMERA_POS, env_cfg.depth_camera_target)
    rot = torch.tensor(wp.quat_to_matrix(cam.q), dtype=torch.float32, device=pos.device).reshape(3, 3)  # cols r, u, -f
    rel = (pos - cam_pos) @ rot  # (right, up, back)
    ahead = -rel[:, 2]
    H, W = depth.shape[-2:]
    focal_px = (H / 2) / torch.tan(torch.tensor(env_cfg.depth_fov_deg / 2).deg2rad())
    u = (W / 2 + focal_px * rel[:, 0] / ahead.clamp_min(1e-3)).floor().long()
    v = (H / 2 - focal_px * rel[:, 1] / ahead.clamp_min(1e-3)).floor().long()
    in_range = (ahead > env_cfg.depth_near) & (ahead < env_cfg.depth_far)
    inside = in_range & (u >= 1) & (u < W - 1) & (v >= 1) & (v < H - 1)
    u, v, m = u.clamp(1, W - 2), v.clamp(1, H - 2), torch.arange(len(pos), device=pos.device)
    nearest = torch.stack([depth[m, 0, v + dv, u + du].float() for dv in (-1, 0, 1) for du in (-1, 0, 1)]).min(0).values
    seen = inside & ((nearest - ahead).abs() < tol_m)
    ray = torch.stack([(u + 0.5 - W / 2) / focal_px, -(v + 0.5 - H / 2) / focal_px, -torch.ones_like(nearest)], -1)
    return seen, cam_pos + (ray * nearest.unsqueeze(-1)) @ rot.T


class FrameNet(torch.nn.Module):
    """One depth frame -> the object's position (m, robot base frame) when it was taken: the student's encoder with no
    proprioception and no memory, and a linear read-out."""

    def __init__(self, depth_shape, cfg):
        super().__init__()
        self.encoder = DepthProprioEncoder(depth_shape, 0, cfg)
        self.head = torch.nn.Linear(self.encoder.out_dim, 3)

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        return self.head(self.encoder({"depth": depth, "proprio": depth.new_zeros(depth.shape[0], 0)}))


def fit(net: torch.nn.Module, a, batch_loss, log_every: int, what: str) -> int:
    """Adam on batch_loss() for --train-minutes (or --max-steps); -> the steps taken. net is left in eval mode."""
    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    t0, step = time.time(), 0
    net.train()
    while time.time() - t0 < a.train_minutes * 60 and step != a.max_steps:
        loss = batch_loss()
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % log_every == 0:
            print(f"  step {step}, {time.time() - t0:.0f} s: {what} {loss.item():.4f}")
    net.eval()
    print(f"trained {step} steps in {time.time() - t0:.0f} s")
    return step


def per_frame_probe(rec: dict, a, net_cfg, env_cfg, train_w: slice, test_w: slice) -> None:
    """Can one 64x64 frame show where the object is? Trained and scored frame by frame, so no sequence to overfit."""
    if "obj_pos" not in rec:
        raise SystemExit(f"{a.recording} was recorded before --per-frame existed (no obj_pos/latency): record again")
    label, palm_dist, valid = frame_labels(rec)
    camera = torch.tensor(scene.CAMERA_POS, device=label.device)

    def frames(worlds: slice):
        sel = valid[:, worlds]
        return rec["depth"][:, worlds][sel], label[:, worlds][sel], palm_dist[:, worlds][sel]  # (M, 1, H, W), (M, 3)
    train_depth, train_label, _ = frames(train_w)
    test_depth, test_label, test_palm_dist = frames(test_w)
    print(f"per-frame: {len(train_label)} training frames, {len(test_label)} held-out frames (object in flight)")
    seen, readout = pixel_readout(test_depth, test_label, env_cfg)
    print(f"the object is seen at its projected pixel in {float(seen.float().mean()):.1%} of the held-out frames "
          f"(nearest return of the 3x3 pixels there within 10 cm of its depth); by its distance from the palm: " +
          ", ".join(f"{band} {float(seen[sel].float().mean()):.0%} of {int(sel.sum())}"
                    for band, sel in distance_bands(test_palm_dist, torch.ones_like(seen)) if sel.any()))
    net = FrameNet(tuple(rec["depth"].shape[2:]), net_cfg).to(a.device)

    def batch_loss():
        idx = torch.randint(0, len(train_label), (a.batch_chunks * 4,), device=a.device)  # frames
        return (net(as_seen(train_depth[idx], net_cfg.depth_far, a.blind)) - train_label[idx]).square().mean()
    fit(net, a, batch_loss, 200, "loss (m^2 per axis)")
    with torch.no_grad():
        est = torch.cat([net(as_seen(d, net_cfg.depth_far, a.blind)) for d in test_depth.split(1024)])
    print(f"\nheld-out worlds ({a.held_out}), per frame: RMS position error (m) by the object's distance from the "
          f"camera")
    dist = (test_label - camera).norm(dim=-1)
    bands = list(zip(CAMERA_DIST_BANDS_M[:-1], CAMERA_DIST_BANDS_M[1:]))
    print(f"{'':<44}" + "".join(f"{f'{lo:.1f}-{hi:.1f} m':>12}" for lo, hi in bands))

    def row(name, guess, label=test_label, dist=dist):
        cells = []
        for lo, hi in bands:
            sel = (dist >= lo) & (dist < hi)
            cells.append(f"{float((guess[sel] - label[sel]).square().sum(-1).mean().sqrt()):.3f}" if sel.any()
                         else "-")
        print(f"{name:<44}" + "".join(f"{c:>12}" for c in cells))
    in_band = [(dist >= lo) & (dist < hi) for lo, hi in bands]
    print(f"{'frames':<44}" + "".join(f"{int(sel.sum()):>12}" for sel in in_band))
    print(f"{'seen at its pixel':<44}" + "".join(
        f"{float(seen[sel].float().mean()) if sel.any() else 0.0:>12.0%}" for sel in in_band))
    row("guess the training frames' mean", train_label.mean(0).expand_as(test_label))
    name = "per-frame net, blind" if a.blind else f"per-frame net ({net_cfg.encoder})"
    row(name, est)
    row(f"{name}, seen frames", est[seen], test_label[seen], dist[seen])
    row("the true pixel's depth, seen frames (oracle)", readout[seen], test_label[seen], dist[seen])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--student", default="checkpoints/student.pt")
    p.add_argument("--teacher", default="checkpoints/teacher.pt")
    p.add_argument("--worlds", type=int, default=32)
    p.add_argument("--held-out", type=int, default=8)  # the last worlds: evaluation only
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--train-minutes", type=float, default=10.0)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--max-steps", type=int, default=None,
                   help="stop after this many Adam steps (for A/Bs at equal steps)")
    p.add_argument("--batch-chunks", type=int, default=64)  # 16-step chunks per gradient step
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--encoder", default=None, help="the fresh net's StudentNetCfg.encoder (default: the student's)")
    p.add_argument("--recording", default=None, help="a .pt file: loaded if it exists, else written after recording")
    p.add_argument("--depth-input", default=StudentNetCfg.depth_input, choices=("nearness", "depth"),
                   help="the fresh net's StudentNetCfg.depth_input (the committed student reads depth)")
    p.add_argument("--blind", action="store_true", help="the control: the fresh net sees only far-value images")
    p.add_argument("--per-frame", action="store_true",
                   help="train a memoryless net to locate the object in single frames instead (its position when the "
                        "frame was taken, robot base frame)")
    p.add_argument("--target", default="now", choices=("now", "observed"),
                   help="the sequence probe's truth: the object minus the palm now, noise-free and undelayed (what "
                        "the committed student's aux head learnt), or as the policy observes it, latency steps old "
                        "(StudentCfg.aux_target's default)")
    p.add_argument("--aux-near-scale", type=float, default=0.0,
                   help="m; > 0: the aux loss weighted by 1 / (|object - palm| + this) (StudentCfg.aux_near_scale)")
    p.add_argument("--image-aux-coef", type=float, default=0.0,
                   help="the sequence probe adds this x the loss of an image head (StudentNetCfg.image_aux) on the "
                        "object's position when each frame was taken, as StudentCfg.image_aux_coef")
    p.add_argument("--image-aux-hidden", type=int, default=0,
                   help="units of the image head's hidden layer (StudentNetCfg.image_aux_hidden); 0: linear")
    p.add_argument("--probes", nargs="+", choices=PROBES, default=None,
                   help="several probes in turn on the one recording, --train-minutes each, in place of --encoder, "
                        "--blind and --per-frame: " + ", ".join(PROBES))
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    a = p.parse_args()
    seed_everything(a.seed)
    student = load_student(a.student, a.device)
    env_cfg = make_env_cfg(EvalArgs(seed=a.seed), "train", policy=student)  # its camera, recorded or loaded
    t0 = time.time()
    if a.recording and os.path.isfile(a.recording):  # no teacher or env to build: the worlds are on disk
        rec = {k: v.to(a.device) for k, v in torch.load(a.recording, weights_only=True).items()}
        if rec["depth"].shape[:2] != (a.steps, a.worlds):
            raise SystemExit(f"{a.recording} holds {tuple(rec['depth'].shape[:2])} (steps, worlds), not "
                             f"({a.steps}, {a.worlds})")
        how = f"loaded from {a.recording}"
    else:
        teacher = load_teacher(a.teacher, a.device)
        env = CatchEnv(a.worlds, a.device, env_cfg)
        t0 = time.time()
        rec = record(env, teacher, a.steps)
        if a.recording:
            torch.save({k: v.cpu() for k, v in rec.items()}, a.recording)
        del env, teacher  # the probes need only the recording
        how = "recorded"
    print(f"{a.steps} steps x {a.worlds} worlds {how} in {time.time() - t0:.0f} s; "
          f"{int(rec['flying'].sum())} world-steps in flight")
    train_w, test_w = slice(0, a.worlds - a.held_out), slice(a.worlds - a.held_out, a.worlds)
    if a.target == "observed":  # what the teacher observes: as old as the depth frame and the proprio beside it
        rec["target"] = observed_target(rec)

    # one probe (the flags) or several in turn (--probes), each with a fresh net seeded alike, on the one recording
    runs = [(name, argparse.Namespace(**{**vars(a), **PROBES[name]})) for name in a.probes] if a.probes else [(None, a)]
    failed = []
    for name, args in runs:
        if name:
            print(f"\n=== probe {name}: {args.encoder}{', blind' if args.blind else ''}"
                  f"{', per frame' if args.per_frame else ''}, {args.train_minutes:g} min", flush=True)
            seed_everything(a.seed)
        fresh_cfg = dataclasses.replace(student.student.cfg, encoder=args.encoder or student.student.cfg.encoder,
                                        depth_input=args.depth_input, image_aux=args.image_aux_coef > 0,
                                        image_aux_hidden=args.image_aux_hidden)
        try:
            if args.per_frame:
                per_frame_probe(rec, args, fresh_cfg, env_cfg, train_w, test_w)
            else:
                sequence_probe(rec, args, student, fresh_cfg, train_w, test_w)
        except Exception:  # noqa: BLE001  (one probe's failure, an OOM say, must not cost the others' results)
            if name is None:
                raise
            traceback.print_exc()
            failed.append(name)
            if torch.cuda.is_available():
                torch.cuda.empty_cache()
    if failed:
        raise SystemExit(f"probes that failed: {' '.join(failed)} (tracebacks above)")


def sequence_probe(rec: dict, a, student, fresh_cfg, train_w: slice, test_w: slice) -> None:
    """A fresh StudentPolicy network trained on the aux loss alone (plus the image head's with --image-aux-coef) over
    16-step chunks of the training worlds, scored on the held-out worlds by distance band next to the committed
    student's aux head."""
    fresh = StudentPolicy(student.student.obs_dims, student.student.num_actions, fresh_cfg).to(a.device)
    fresh.proprio_normalizer.update(rec["proprio"][:, train_w].reshape(-1, rec["proprio"].shape[-1]))
    # chunks of SEQ_LEN steps of the training worlds, each started from zero state (as a fresh episode would be)
    T = (a.steps // SEQ_LEN) * SEQ_LEN

    def chunk(x: torch.Tensor) -> torch.Tensor:  # (T, worlds, ...) -> (SEQ_LEN, chunks, ...)
        x = x[:T, train_w]
        return x.reshape(T // SEQ_LEN, SEQ_LEN, *x.shape[1:]).transpose(0, 1).reshape(SEQ_LEN, -1, *x.shape[2:])
    if a.image_aux_coef > 0:  # the image head's truth: where the object was when the frame was taken (in flight)
        if "obj_pos" not in rec:
            raise SystemExit(f"{a.recording} was recorded before --image-aux-coef existed (no obj_pos): record again")
        rec["frame_pos"], _, rec["frame_valid"] = frame_labels(rec)
    data = {k: chunk(rec[k]) for k in ("depth", "proprio", "target", "starts")
            + (("frame_pos", "frame_valid") if a.image_aux_coef > 0 else ())}
    n_chunks = data["depth"].shape[1]

    def batch_loss():
        idx = torch.randint(0, n_chunks, (a.batch_chunks,), device=a.device)
        _, aux, *image = fresh.sequence({"depth": as_seen(data["depth"][:, idx], fresh_cfg.depth_far, a.blind),
                                         "proprio": data["proprio"][:, idx]}, fresh.initial_hidden(a.batch_chunks),
                                        data["starts"][:, idx], image_aux=a.image_aux_coef > 0)
        loss = aux_square_error(aux[..., :3], data["target"][:, idx], a.aux_near_scale)
        if image:  # over the frames with a known position, as train_student's distill_loss
            loss = loss + a.image_aux_coef * masked_square_error(image[0], data["frame_pos"][:, idx],
                                                                 data["frame_valid"][:, idx])
        return loss
    fit(fresh, a, batch_loss, 100, "aux loss" + (" + image aux" if a.image_aux_coef > 0 else ""))
    print(f"\nheld-out worlds ({a.held_out}), in flight: RMS position error (m) by true object-palm distance")
    truth = rec["target"][:, test_w]
    bands = list(distance_bands(truth.norm(dim=-1), rec["flying"][:, test_w]))
    print(f"{'':<44}" + "".join(f"{band:>12}" for band, _ in bands))
    band_mean = torch.zeros_like(truth)
    for _, sel in bands:
        band_mean[sel] = truth[sel].mean(0)
    report("guess the band's mean (spread)", band_mean, rec, test_w)
    report(f"committed student ({os.path.basename(a.student)})", aux_estimates(student.student, rec, test_w)[0], rec,
           test_w)
    fresh_name = "fresh net, blind" if a.blind else f"fresh net ({fresh_cfg.encoder})"
    if a.image_aux_coef > 0:
        fresh_name += f", image head x{a.image_aux_coef:g}" + (f" (MLP {a.image_aux_hidden})" if a.image_aux_hidden else "")
    aux, image = aux_estimates(fresh, rec, test_w, a.blind, image_aux=a.image_aux_coef > 0)
    report(f"{fresh_name}" + ("" if a.image_aux_coef > 0 else ", aux loss only"), aux, rec, test_w)
    if image is not None:  # the image head itself, on the frames it was trained on (position when taken)
        valid, label = rec["frame_valid"][:, test_w], rec["frame_pos"][:, test_w]
        dist = (label - torch.tensor(scene.CAMERA_POS, device=label.device)).norm(dim=-1)
        cells = []
        for lo, hi in zip(CAMERA_DIST_BANDS_M[:-1], CAMERA_DIST_BANDS_M[1:]):
            sel = valid & (dist >= lo) & (dist < hi)
            cells.append(f"{lo:.1f}-{hi:.1f} m {float((image[sel] - label[sel]).square().sum(-1).mean().sqrt()):.3f}"
                         f" ({int(sel.sum())})" if sel.any() else f"{lo:.1f}-{hi:.1f} m -")
        print("image head, held-out frames of a thrown object: RMS error (m) of its position when the frame was "
              "taken, by its distance from the camera: " + ", ".join(cells))


if __name__ == "__main__":
    main()
