"""What the student can see: how many depth pixels the thrown object covers through its flight, at 64x64 and 128x128.

Replays the 25 benchmark tosses (assets/benchmark_tosses.json) with the arm holding its start pose, renders the depth
camera behind the robot (env.render_depth(): the true depth, before noise, dropout and latency) at every control step,
and counts the object's pixels: those whose depth differs by more than 2 cm from a second image of the same state with
the object moved 50 m up (out of view). Pixels the robot hides, or beyond the far clip (CatchEnvCfg.depth_far), are not
seen, as for the student.

Run from the repository root (CPU is enough, ~2 minutes with a warm kernel cache):
    python docs/depth_visibility.py [--px 64 128] [--aim 0.6 0 0.35]
    python docs/depth_visibility.py --geometry  # ~10 s: 4096 full-range throws, four camera aims, no rendering

--geometry samples throws at the full ranges (throw stage 1), follows each ballistic flight (no spin, no drag) from
launch to its target, and prints for the camera position and several aim points the share of the flight with the
object's centre inside the field of view (and where it leaves it), and the share farther than the far clip.

Prints, per resolution, the object's pixel count by its distance from the camera (median, and the share of steps with
no pixel at all, and the share whose centre lies outside the camera's field of view), and by the share of the flight
done.
"""
import argparse
import os
import sys

import torch
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
wp.config.enable_backward = False

import scene  # noqa: E402
from env import BENCHMARK_TOSSES, CatchEnv, CatchEnvCfg  # noqa: E402

DIST_BINS = (0.0, 1.0, 1.5, 2.0, 2.5, 3.0, float("inf"))  # m, object centre to camera
FLIGHT_BINS = (0.0, 0.25, 0.5, 0.75, 1.0)  # share of the time from launch to the arrival at the target


def view_angles(ray: torch.Tensor, aim) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For rays (..., 3) from the camera (at scene.CAMERA_POS, looking at `aim`, up +z as scene.look_at): the distance
    along the optical axis, the elevation above it and the azimuth beside it (deg, unsigned)."""
    camera = torch.tensor(scene.CAMERA_POS, device=ray.device)
    forward = torch.tensor(aim, dtype=torch.float32, device=ray.device) - camera
    forward = forward / forward.norm()
    right = torch.linalg.cross(forward, torch.tensor([0.0, 0.0, 1.0], device=ray.device))
    right = right / right.norm()
    up = torch.linalg.cross(right, forward)
    ahead = ray @ forward
    return ahead, torch.rad2deg(torch.atan2(ray @ up, ahead)), torch.rad2deg(torch.atan2((ray @ right).abs(), ahead))


def object_pixels(env: CatchEnv) -> torch.Tensor:
    """(N,) the object's pixels in the true depth of the env's current state: those that change by more than 2 cm when
    the object is moved 50 m up (out of view). The state the physics continues from is left as it was."""
    obj_body = env.scene.body["object"]
    depth = env.render_depth().clone()
    pose = env.body_q[:, obj_body].clone()
    env.body_q[:, obj_body, 2] += 50.0
    without_object = env.render_depth()
    env.body_q[:, obj_body] = pose
    return ((depth - without_object).abs() > 0.02).flatten(1).sum(-1)


def visibility(px: int, device: str = "cpu", aim=scene.CAMERA_TARGET) -> list[tuple[float, float, int]]:
    """(distance to the camera in m, flight share, object pixels) for every world and step of the flight."""
    cfg = CatchEnvCfg(depth=True, depth_width=px, depth_height=px, toss_file=BENCHMARK_TOSSES,
                      throw_curriculum=False, object_curriculum=False, depth_camera_target=tuple(aim))
    env = CatchEnv(25, device, cfg)
    env.reset()
    hold = torch.zeros(env.num_envs, env.num_actions, device=env.device)
    camera = torch.tensor(scene.CAMERA_POS, device=env.device)
    half_fov = cfg.depth_fov_deg / 2  # deg; square images: the same both ways
    flight_time = torch.zeros(env.num_envs, device=env.device)
    launched_at = torch.full((env.num_envs,), -1, device=env.device)
    done_once = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
    rows = []
    for t in range(1, 300):
        _, _, done, info = env.step(hold)
        pixels = object_pixels(env)
        waiting = info["waiting"]
        new = (~waiting) & (launched_at < 0)
        launched_at = torch.where(new, torch.full_like(launched_at, t), launched_at)
        # the toss's own flight time to the target: speed-independent share of the flight done
        flight_time = torch.where(new, env._flight_time(env.toss_start, env.toss_vel, env.toss_target), flight_time)
        flying = (~waiting) & (~done_once) & (launched_at > 0)
        obj_pos = env.frames()[3]
        dist = (obj_pos - camera).norm(dim=-1)
        share = (t - launched_at) * env.control_dt / flight_time.clamp_min(1e-3)
        ahead, elevation, azimuth = view_angles(obj_pos - camera, cfg.depth_camera_target)
        in_view = (ahead > 0) & (elevation.abs() < half_fov) & (azimuth < half_fov)
        for i in torch.nonzero(flying & (share <= 1.0)).flatten().tolist():
            rows.append((float(dist[i]), float(share[i]), int(pixels[i]), bool(in_view[i])))
        done_once |= done & (launched_at > 0)
        if bool(done_once.all()):
            break
    return rows


def geometry(throws: int = 4096) -> None:
    env = CatchEnv(8, "cpu", CatchEnvCfg(seed=0))
    env.gravity = env.gravity[:1].expand(throws, 3).clone()  # _sample_tosses reads one gravity per throw
    start, vel, _, target = env._sample_tosses(throws, stage=1.0)
    flight = env._flight_time(start, vel, target)
    t = torch.linspace(0, 1, 41)[None, :, None] * flight[:, None, None]  # (throws, 41, 1) s
    pos = start[:, None] + vel[:, None] * t + 0.5 * env.gravity[:, None] * t ** 2
    camera = torch.tensor(scene.CAMERA_POS)
    half_fov = CatchEnvCfg().depth_fov_deg / 2
    far = CatchEnvCfg().depth_far
    print(f"{throws} full-range throws, launch to target; camera at {scene.CAMERA_POS} m, {2 * half_fov:g} deg field "
          f"of view; share of the flight:")
    print("  aim point (m) | centre in view | above the image | beside it | below it | in view, last quarter | "
          f"farther than {far:g} m")
    for aim in ((0.6, 0.0, 0.35), (0.6, 0.0, 0.6), (0.6, 0.0, 0.9), (0.6, 0.0, 1.1)):
        ray = pos - camera
        ahead, elevation, azimuth = view_angles(ray, aim)
        in_view = (ahead > 0) & (elevation.abs() < half_fov) & (azimuth < half_fov)
        beside = (azimuth >= half_fov) & (elevation.abs() < half_fov)
        shares = [in_view, elevation >= half_fov, beside, elevation <= -half_fov]
        cells = [f"{m.float().mean().item():.0%}" for m in shares] + [f"{in_view[:, 30:].float().mean().item():.0%}",
                                                                       f"{(ray.norm(dim=-1) > far).float().mean().item():.0%}"]
        print(f"  {aim} | " + " | ".join(cells))


def table(rows, key: int, bins, label: str, unit: str) -> None:
    print(f"  {label} | steps | median px | no pixel | centre outside the field of view")
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = [r for r in rows if lo <= r[key] < hi or (hi == bins[-1] and r[key] == hi)]
        if sel:
            px = torch.tensor([r[2] for r in sel], dtype=torch.float32)
            out = sum(not r[3] for r in sel) / len(sel)
            print(f"  {lo:g}-{hi:g} {unit} | {len(px)} | {px.median().item():.0f} | {(px == 0).float().mean().item():.0%}"
                  f" | {out:.0%}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--px", type=int, nargs="+", default=[64, 128])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--aim", type=float, nargs=3, default=scene.CAMERA_TARGET, metavar=("X", "Y", "Z"),
                        help="the point the camera looks at, m (the first aim: 0.6 0 0.35)")
    parser.add_argument("--geometry", action="store_true", help="only the field-of-view shares of 4096 throws")
    args = parser.parse_args()
    if args.geometry:
        geometry()
        return
    for px in args.px:
        rows = visibility(px, args.device, args.aim)
        print(f"{px}x{px}, camera aimed at {tuple(args.aim)} m, 25 benchmark tosses, {len(rows)} flight steps (far "
              f"clip {CatchEnvCfg().depth_far} m):")
        table(rows, 0, DIST_BINS, "object-camera distance", "m")
        table(rows, 1, FLIGHT_BINS, "share of the flight", "")


if __name__ == "__main__":
    main()
