"""How well the depth frame locates the thrown object: CatchEnvCfg.proprio_object "detect_vel" against the truth.

The committed teacher catches in its training env (train_student.make_env: its saved settings, frozen curricula,
random tosses, the student's camera), with the detection on. At every step with the object thrown, the detection the
student receives (the centroid of the object's pixels in its delayed, noisy frame, back-projected) is compared with
the object's position as the teacher observes it (obs["policy"], as old as that frame, 1 cm noise), by the object's
distance from the palm, and in flight (0.3 m or more from the palm) by the object's scale (the student catches the
smallest scales least well against the teacher: docs/benchmarks.md, forty-sixth session). The student's learnt aux
heads are the yardstick: docs/benchmarks.md, "The third student".
The velocity the detections' fit gives ("detect_vel": the same centroid, then the fit's velocity) is compared with
the object's true velocity at the frame's time (the critic's, noise-free, taken as many steps back as the world's
latency).

Run from the repository root (CPU, ~3 min for the defaults with a warm kernel cache):
    python docs/object_detect_accuracy.py [--worlds 32] [--steps 260] [--frames 8] [--px 64] [--supersample 1]
        [--teacher checkpoints/teacher.pt] [--out F.json]
"""
import argparse
import dataclasses
import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

BANDS = (0.0, 0.3, 0.6, 1.2, 3.0, float("inf"))  # m, object to palm (as the aux diagnosis bins them)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--teacher", default="checkpoints/teacher.pt")
    p.add_argument("--worlds", type=int, default=32)
    p.add_argument("--steps", type=int, default=260)
    p.add_argument("--px", type=int, default=64, help="square depth image (px)")
    p.add_argument("--supersample", type=int, default=1,
                   help="the detection's render, times --px per side (odd; CatchEnvCfg.detect_supersample)")
    p.add_argument("--frames", type=int, default=8, help="detections the velocity fit spans (detect_vel_frames)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="write the table as JSON here")
    args = p.parse_args(argv)
    if not os.path.isfile(args.teacher):
        p.error(f"no such checkpoint: {args.teacher}")
    if args.worlds < 1 or args.steps < 1 or args.px < 8:
        p.error("--worlds and --steps must be >= 1, --px >= 8")

    import warp as wp
    wp.config.enable_backward = False
    import train_student as ts
    from models import reset_hidden
    from tqdm import tqdm

    cfg = ts.StudentCfg(device=args.device, num_envs=args.worlds, num_minibatches=1, teacher=args.teacher,
                        seed=args.seed, depth_width=args.px, depth_height=args.px, proprio_object="detect_vel",
                        detect_vel_frames=args.frames, detect_supersample=args.supersample)
    teacher, payload = ts.load_teacher(cfg.teacher, args.device)
    cfg = ts.fill_from_teacher(cfg, payload)
    env = ts.make_env(cfg, payload)
    obs, hidden = env.reset(), teacher.initial_hidden(args.worlds, args.device)
    band_of, seen, err, known, vel_err, true_speed, scale_of = [], [], [], [], [], [], []
    scales = torch.tensor(env.cfg.object_scales, device=env.device)
    true_vel_hist = []  # the critic's velocity at each step, to take each world's as old as its frame
    with torch.no_grad():
        for _ in tqdm(range(args.steps), unit="step"):
            thrown = env.obs_field(obs["policy"], "thrown")[:, 0] > 0.5
            truth = env.obs_field(obs["policy"], "obj_pos")
            detect, track = obs["proprio"][:, -8:-4], obs["proprio"][:, -4:]
            true_vel_hist.append(env.obs_field(obs["critic"], "obj_vel"))
            frame_age = env.obs_latency.clamp(max=len(true_vel_hist) - 1)
            true_vel = torch.stack(true_vel_hist)[-1 - frame_age, env.arange]
            known.append(track[thrown, 3] > 0), true_speed.append(true_vel[thrown].norm(dim=-1))
            vel_err.append(track[thrown, :3] - true_vel[thrown])
            true_vel_hist = true_vel_hist[-(env.hist_len + 1):]
            dist = env.obs_field(obs["policy"], "obj_minus_palm").norm(dim=-1)
            band = torch.bucketize(dist, torch.tensor(BANDS[1:-1], device=dist.device))
            band_of.append(band[thrown]), seen.append(detect[thrown, 3] > 0.5)
            scale = env.obs_field(obs["critic"], "obj_scale")  # the critic's: noise-free
            scale_of.append((scale[thrown] - scales).abs().argmin(-1))
            err.append((detect[thrown, :3] - truth[thrown]))
            action, hidden = teacher.act_deterministic({"policy": obs["policy"], "critic": obs["critic"]}, hidden)
            obs, _, done, _ = env.step(action.clamp(-1.0, 1.0))
            hidden = reset_hidden(hidden, done)
    band_of, seen, err = torch.cat(band_of), torch.cat(seen), torch.cat(err)
    known, vel_err, true_speed = torch.cat(known), torch.cat(vel_err), torch.cat(true_speed)
    scale_of = torch.cat(scale_of)
    rows = []
    print(f"{args.worlds} worlds x {args.steps} steps, {args.px}x{args.px} (detection at x{args.supersample}), "
          f"teacher {args.teacher}: "
          f"{band_of.numel()} world-steps with the object thrown")
    print(f"{'object-palm band':>18} | {'steps':>6} | {'detected':>8} | RMS error x/y/z (m), detected steps | median |error| "
          f"| velocity known | its RMS error x/y/z (m/s) | median |error| | median true speed")
    for b in range(len(BANDS) - 1):
        sel = band_of == b
        hit = sel & seen
        n, k = int(sel.sum()), int(hit.sum())
        rms = err[hit].pow(2).mean(0).sqrt().tolist() if k else [float("nan")] * 3
        med = float(err[hit].norm(dim=-1).median()) if k else float("nan")
        tracked = sel & known
        kv = int(tracked.sum())
        vel_rms = vel_err[tracked].pow(2).mean(0).sqrt().tolist() if kv else [float("nan")] * 3
        vel_med = float(vel_err[tracked].norm(dim=-1).median()) if kv else float("nan")
        speed_med = float(true_speed[tracked].median()) if kv else float("nan")
        rows.append({"band_m": [BANDS[b], BANDS[b + 1]], "steps": n, "detected": k / n if n else float("nan"),
                     "rms_xyz_m": rms, "median_error_m": med, "velocity_known": kv / n if n else float("nan"),
                     "velocity_rms_xyz_m_s": vel_rms, "velocity_median_error_m_s": vel_med,
                     "true_speed_median_m_s": speed_med})
        print(f"{BANDS[b]:>7.1f}-{BANDS[b + 1]:<4.1f} m    | {n:>6} | {100 * k / max(n, 1):>7.1f}% | "
              f"{rms[0]:.3f}/{rms[1]:.3f}/{rms[2]:.3f} | {med:.3f} | {100 * kv / max(n, 1):.1f}% | "
              f"{vel_rms[0]:.2f}/{vel_rms[1]:.2f}/{vel_rms[2]:.2f} | {vel_med:.2f} | {speed_med:.2f}")
    print(f"{'in flight, scale':>18} | {'steps':>6} | {'detected':>8} | median |error| (m) | velocity known | median "
          f"velocity |error| (m/s)")
    by_scale = []
    for i, value in enumerate(env.cfg.object_scales):
        sel = (scale_of == i) & (band_of >= 1)  # 0.3 m or more from the palm
        hit, tracked = sel & seen, sel & known
        n, k, kv = int(sel.sum()), int(hit.sum()), int(tracked.sum())
        med = float(err[hit].norm(dim=-1).median()) if k else float("nan")
        vel_med = float(vel_err[tracked].norm(dim=-1).median()) if kv else float("nan")
        by_scale.append({"scale": value, "steps": n, "detected": k / n if n else float("nan"), "median_error_m": med,
                         "velocity_known": kv / n if n else float("nan"), "velocity_median_error_m_s": vel_med})
        print(f"{value:>18g} | {n:>6} | {100 * k / max(n, 1):>7.1f}% | {med:.3f} | {100 * kv / max(n, 1):.1f}% | "
              f"{vel_med:.2f}")
    result = {"teacher": args.teacher, "worlds": args.worlds, "steps": args.steps, "px": args.px,
              "supersample": args.supersample,
              "device": args.device, "seed": args.seed, "bands": rows, "in_flight_by_scale": by_scale,
              "detected_overall": float(seen.float().mean()) if seen.numel() else float("nan"),
              "env_cfg": {k: v for k, v in dataclasses.asdict(env.cfg).items()
                          if k in ("depth_noise", "depth_dropout", "obs_latency_steps", "depth_far", "detect_vel_frames")}}
    print(f"detected in {100 * result['detected_overall']:.1f}% of the thrown world-steps")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
    return result


if __name__ == "__main__":
    main()
