"""Compile this project's CUDA kernels ahead of time on a machine without a GPU, so a GPU session skips the cold compile.

A fresh GPU machine spends minutes compiling Warp's kernels (Newton, MuJoCo-Warp and ours) before the first step.
Warp's NVRTC runs without a GPU, so this script builds the scenes the GPU session uses on the CPU (the teacher's env
with the depth camera, a few steps of random actions: every kernel the step launches gets loaded), then compiles each
loaded module for a CUDA architecture, at the module's CUDA block size, into Warp's kernel cache under the name a GPU
run looks up, and packs those
binaries into one archive for `docs/gpu_session.sh` (WARP_CACHE_TAR). A module whose code or options differ on the
GPU (a kernel built for the world count, say) is simply not found there and compiles as before: nothing can be
wrong, only missing.

Run from the repository root (CPU; a few minutes on 2 cores):
    python docs/warp_aot.py --out .gpu/warp_cache.part.00 [--arch 90] [--worlds 4]
The archive unpacks under ~/.cache (warp/<version>/...), as gpu_session.sh does with WARP_CACHE_TAR.
The GPU run names its binaries .sm<arch>.cubin when its driver is older than Warp's CUDA toolkit (the lent machines:
driver CUDA 13.0, warp 1.19's toolkit 13.x) and .ptx otherwise; this script writes cubins (H100 and H200: sm_90).
"""
import argparse
import gc
import os
import subprocess
import sys
import time

import torch
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def loaded_modules() -> list:
    """Every Warp module with a loaded CPU binary, including the per-closure ones not registered by name."""
    from warp._src.context import Module

    return [m for m in gc.get_objects() if isinstance(m, Module) and m.execs]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="the .tar.xz to write (e.g. .gpu/warp_cache.part.00)")
    parser.add_argument("--arch", type=int, default=90, help="CUDA compute capability (90: H100, H200)")
    parser.add_argument("--worlds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=8, help="random-action control steps per scene")
    args = parser.parse_args()

    from env import CatchEnv, CatchEnvCfg

    t0 = time.time()
    # the teacher's scene (training and evaluation) and the student's (the same plus the camera): one env covers both
    env = CatchEnv(args.worlds, "cpu", CatchEnvCfg(depth=True, overhand_pose="palm_forward"))
    env.reset()
    for _ in range(args.steps):
        env.step(torch.rand(args.worlds, env.num_actions) * 2 - 1)
    env.physics.time_collision(1)
    print(f"CPU scene built and stepped in {time.time() - t0:.0f} s", flush=True)

    modules = loaded_modules()
    compiled, failed, t1 = [], [], time.time()
    for i, m in enumerate(modules):
        # a CPU launch runs with block_dim 1, a CUDA one with the module's block_dim (part of the module hash);
        # tile kernels launched with their own block_dim on the GPU are not covered
        for block_dim in (m.options["block_dim"],):
            try:
                m._compile(None, output_arch=args.arch, options=m.resolve_options(wp.config, block_dim=block_dim))
                compiled.append(os.path.join(wp.config.kernel_cache_dir, m.get_module_identifier(block_dim=block_dim)))
            except Exception as e:  # noqa: BLE001 - one module that will not build is compiled on the GPU instead
                failed.append(f"{m.name} (block_dim {block_dim}): {type(e).__name__}: {str(e).splitlines()[0][:120]}")
        if (i + 1) % 20 == 0:
            print(f"  {i + 1}/{len(modules)} modules, {time.time() - t1:.0f} s", flush=True)
    print(f"compiled {len(compiled)} module variants for sm_{args.arch} in {time.time() - t1:.0f} s; "
          f"{len(failed)} failed", flush=True)
    for line in failed:
        print("  failed:", line)

    cache_root = os.path.dirname(os.path.dirname(os.path.abspath(wp.config.kernel_cache_dir)))  # ~/.cache
    files = []
    for d in sorted(set(compiled)):
        for name in os.listdir(d):
            if name.endswith((f".sm{args.arch}.cubin", ".meta")):
                files.append(os.path.relpath(os.path.join(d, name), cache_root))
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "wb") as f:
        tar = subprocess.Popen(["tar", "-C", cache_root, "-cf", "-", *files], stdout=subprocess.PIPE)
        subprocess.run(["xz", "-T0", "-6"], stdin=tar.stdout, stdout=f, check=True)
        if tar.wait() != 0:
            sys.exit("tar failed")
    print(f"wrote {args.out}: {len(files)} files, {os.path.getsize(args.out) / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
