"""Compile this project's CUDA kernels ahead of time on a machine without a GPU, so a GPU session skips the cold compile.

A fresh GPU machine spends minutes compiling Warp's kernels (Newton, MuJoCo-Warp and ours) before the first step.
Warp's NVRTC runs without a GPU, so this script builds the scenes the GPU session uses on the CPU (the teacher's env
with the depth camera, a few steps of random actions: every kernel the step launches gets loaded), then compiles each
module state the run loads for a CUDA architecture, at the block size its launch asks for on a GPU, into Warp's
kernel cache under the name a GPU run looks up, and packs those binaries into one archive for `docs/gpu_session.sh` (WARP_CACHE_TAR). A module whose code or options differ on the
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


class LaunchRecorder:
    """Compiles, for the CUDA arch, every module state the CPU run loads, at the block size its launch asked for.

    A module's hash changes as kernels (generic overloads, closures) join it during the run, and each state the GPU
    loads is compiled there; a CPU launch runs with block_dim 1 whatever it asked for, so the request is read from
    the launch call (tile kernels ask for their own) and the module default used otherwise."""

    def __init__(self, arch: int):
        import threading

        import warp._src.context as wpc

        self.arch, self.wpc, self.local = arch, wpc, threading.local()
        self.done, self.failed, self.dirs = set(), [], set()
        self._launch, self._launch_tiled, self._load = wpc.launch, wpc.launch_tiled, wpc.Module.load
        recorder = self

        def launch(kernel, *args, **kwargs):
            asked = getattr(recorder.local, "tiled", None)  # launch_tiled has already made it 1 on the CPU
            recorder.local.block_dim = asked or kwargs.get("block_dim") or (args[11] if len(args) > 11 else None)
            try:
                return recorder._launch(kernel, *args, **kwargs)
            finally:  # a load outside a launch (wp.load_module, say) uses the module default
                recorder.local.block_dim = None

        def launch_tiled(*args, **kwargs):
            recorder.local.tiled = kwargs.get("block_dim")
            try:
                return recorder._launch_tiled(*args, **kwargs)
            finally:
                recorder.local.tiled = None

        def load(module, device, block_dim=None, *args, **kwargs):
            exec_ = recorder._load(module, device, block_dim, *args, **kwargs)
            requested = getattr(recorder.local, "block_dim", None) or module.options["block_dim"]
            recorder.compile(module, requested)
            return exec_

        wpc.launch, wp.launch, wpc.launch_tiled, wp.launch_tiled, wpc.Module.load = launch, launch, launch_tiled, \
            launch_tiled, load

    def compile(self, module, block_dim: int):
        key = (module.name, module.get_module_hash(block_dim), block_dim)
        if key in self.done:
            return
        self.done.add(key)
        try:
            module._compile(None, output_arch=self.arch, options=module.resolve_options(wp.config, block_dim=block_dim))
            self.dirs.add(os.path.join(wp.config.kernel_cache_dir, module.get_module_identifier(block_dim)))
        except Exception as e:  # noqa: BLE001 - a module that will not build here is compiled on the GPU instead
            self.failed.append(f"{module.name} (block_dim {block_dim}): {type(e).__name__}: "
                               f"{str(e).splitlines()[0][:120]}")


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

    recorder = LaunchRecorder(args.arch)  # before any kernel loads
    from env import CatchEnv, CatchEnvCfg

    t0 = time.time()
    # the teacher's scene (training and evaluation) and the student's (the same plus the camera): one env covers both
    env = CatchEnv(args.worlds, "cpu", CatchEnvCfg(depth=True, overhand_pose="palm_forward"))
    env.reset()
    for _ in range(args.steps):
        env.step(torch.rand(args.worlds, env.num_actions) * 2 - 1)
    env.physics.time_collision(1)
    # the same camera writing each pixel's hit shape too, as CatchEnvCfg.proprio_object "detect" renders it
    shape_index = env.camera.allocate_image_shape_index(args.worlds, env.cfg.depth_width, env.cfg.depth_height)
    env.camera.update(env.physics.state_0, env.camera_tf, env.camera_rays, forward_depth_image=env.depth_image,
                      shape_index_image=shape_index)
    for m in loaded_modules():  # and every module's final state at its default block size
        recorder.compile(m, m.options["block_dim"])
    print(f"built and stepped the CPU scene, compiling {len(recorder.done)} module states for sm_{args.arch}, in "
          f"{time.time() - t0:.0f} s; {len(recorder.failed)} failed", flush=True)
    for line in recorder.failed:
        print("  failed:", line)

    cache_root = os.path.dirname(os.path.dirname(os.path.abspath(wp.config.kernel_cache_dir)))  # ~/.cache
    files = []
    for d in sorted(recorder.dirs):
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
