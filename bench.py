"""Throughput benchmarks of the physics scene (and, with `env`, of the whole environment).

    python bench.py scene --worlds 1024 4096 8192        # robot + object slot, raw physics
    python bench.py env --worlds 1024 4096 8192          # CatchEnv.step with random actions

`scene` builds N worlds of robot + the 12 training objects (x the env's scale bins) as body
variants, drops an object into every hand and moves the fingers at random, and reports the
finalize time, GPU memory and graph-captured control steps/s (each `substeps` solver steps with
collision detection before each). It also times one re-selection of every world's object variant
plus the solver notification, the cost a batched reset pays. Results go to stdout as a table and to
`--json` if given.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp

wp.config.quiet = True


def _gpu_mem_gb(device) -> float:
    if not wp.get_device(device).is_cuda:
        return float("nan")
    import torch

    free, total = torch.cuda.mem_get_info()
    return (total - free) / 2**30


def bench_scene(num_worlds: int, device: str, substeps: int, dt: float, steps: int, scales) -> dict:
    import newton
    import scene

    objects, base_dir = scene.load_objects(split="train")
    mem0 = _gpu_mem_gb(device)
    t0 = time.perf_counter()
    sc = scene.build_scene(num_worlds, objects, scales, base_dir=base_dir, device=device)
    wp.synchronize_device(device)
    finalize_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    physics = scene.Physics(sc, dt=dt, substeps=substeps)
    wp.synchronize_device(device)
    solver_init_s = time.perf_counter() - t0
    model, nq = sc.model, sc.coords_per_world
    rng = np.random.default_rng(0)

    # every world: underhand pose, a random variant, the object 10 cm above its palm
    q = physics.state_0.joint_q.numpy().reshape(num_worlds, nq)
    q[:, :6] = scene.ARM_HOME_UNDERHAND
    physics.state_0.joint_q.assign(q.flatten())
    newton.eval_fk(model, physics.state_0.joint_q, physics.state_0.joint_qd, physics.state_0)
    body_q = physics.state_0.body_q.numpy().reshape(num_worlds, sc.bodies_per_world, 7)
    palm = body_q[0, sc.body["palm"]]
    tf = wp.transform(wp.vec3(*palm[:3]), wp.quat(*palm[3:]))
    centre = np.array(wp.transform_point(tf, wp.vec3(*sc.frames["palm_center"][1])))
    q[:, 22:25] = centre + np.array([0.0, 0.0, 0.12]) + rng.normal(0, 0.01, (num_worlds, 3))
    q[:, 25:29] = (0, 0, 0, 1)
    physics.state_0.joint_q.assign(q.flatten())
    newton.eval_fk(model, physics.state_0.joint_q, physics.state_0.joint_qd, physics.state_0)
    variant_ids = wp.array(rng.integers(0, len(sc.variants), num_worlds).astype(np.int32), dtype=wp.int32, device=device)
    object_bodies = wp.array(
        (np.arange(num_worlds) * sc.bodies_per_world + sc.body["object"]).astype(np.int32), dtype=wp.int32, device=device
    )
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    flags = model.select_body_variants(variant_ids, bodies=object_bodies)
    physics.solver.notify_model_changed(flags)
    wp.synchronize_device(device)
    select_notify_s = time.perf_counter() - t0
    # time it again now that everything is compiled
    t0 = time.perf_counter()
    for _ in range(5):
        flags = model.select_body_variants(variant_ids, bodies=object_bodies)
        physics.solver.notify_model_changed(flags)
    wp.synchronize_device(device)
    select_notify_s = (time.perf_counter() - t0) / 5

    targets = physics.control.joint_target_q.numpy().reshape(num_worlds, nq)
    targets[:, :22] = q[:, :22]
    hand_targets = [wp.array(np.concatenate([targets[:, :6], rng.uniform(0.0, 1.2, (num_worlds, 16))], 1), dtype=float, device=device)
                    for _ in range(4)]
    target_view = physics.control.joint_target_q.reshape((num_worlds, nq))
    for _ in range(10):  # warm-up
        physics.step()
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    for k in range(steps):
        if k % 25 == 0:  # new random finger targets every half second
            _copy_cols(hand_targets[(k // 25) % 4], target_view)
        physics.step()
    wp.synchronize_device(device)
    elapsed = time.perf_counter() - t0
    contacts = int(physics.contacts.rigid_contact_count.numpy()[0])
    overflow = int(np.count_nonzero(physics.observables.overflow.numpy()))
    obj_z = physics.state_0.body_q.numpy().reshape(num_worlds, sc.bodies_per_world, 7)[:, sc.body["object"], 2]
    return {
        "worlds": num_worlds,
        "variants": len(sc.variants),
        "shapes_per_world": sc.shapes_per_world,
        "finalize_s": round(finalize_s, 2),
        "solver_init_s": round(solver_init_s, 2),
        "gpu_mem_gb": round(_gpu_mem_gb(device) - mem0, 2),
        "control_steps_per_s": round(steps * num_worlds / elapsed),
        "physics_substeps_per_s": round(steps * substeps * num_worlds / elapsed),
        "ms_per_control_step": round(1000 * elapsed / steps, 3),
        "select_variants_notify_ms": round(1000 * select_notify_s, 2),
        "contacts_at_end": contacts,
        "contacts_per_world": round(contacts / num_worlds, 2),
        "worlds_overflowing": overflow,
        "objects_held_share": round(float(np.mean(obj_z > 0.15)), 3),
        "dt": dt,
        "substeps": substeps,
    }


@wp.kernel
def _copy_cols_kernel(src: wp.array2d[float], dst: wp.array2d[float]):
    w, j = wp.tid()
    dst[w, j] = src[w, j]


def _copy_cols(src, dst):
    wp.launch(_copy_cols_kernel, dim=src.shape, inputs=[src], outputs=[dst], device=src.device)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["scene", "env"])
    parser.add_argument("--worlds", type=int, nargs="+", default=[1024, 4096, 8192])
    parser.add_argument("--device", default=None)
    parser.add_argument("--substeps", type=int, default=10)
    parser.add_argument("--dt", type=float, default=0.002)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--scales", type=float, nargs="+", default=[0.8, 1.0, 1.2, 1.4, 1.6])
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    wp.config.enable_backward = False
    device = args.device or ("cuda:0" if wp.get_cuda_device_count() > 0 else "cpu")
    results = []
    for n in args.worlds:
        if args.what == "scene":
            r = bench_scene(n, device, args.substeps, args.dt, args.steps, tuple(args.scales))
        else:
            import env as catch_env

            r = catch_env.benchmark(n, device, args.steps)
        r["device"] = wp.get_device(device).name
        results.append(r)
        print(json.dumps(r), flush=True)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(results, f, indent=1)
    keys = list(results[0])
    print(" | ".join(keys))
    for r in results:
        print(" | ".join(str(r[k]) for k in keys))


if __name__ == "__main__":
    main()
