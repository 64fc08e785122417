"""Live browser viewer for CatchEnv (Newton's ViewerViser): robots, objects, planned throw arcs, outcome markers.

    python viewer.py --demo                                   # 4 worlds with an open hand (CPU is fine)
    python viewer.py --replay results/train/episodes.npz      # play back what `evaluate.py --record` saved

In code, once per env step (it throttles itself):
    v = Viewer(env, host="127.0.0.1", port=8080, worlds=16)   # prints the URL to open
    v.update(env, done, info)                                 # done/info optional (outcomes are inferred without)
    v.close()
Training scripts: `viewer.attach(env, cfg)` reads cfg.view_host / view_port / view_worlds / view_every when present.

What is drawn, per shown world (on a grid, `spacing` = 3.5 m apart): the scene, the planned ballistic arc of the
world's current (or, while it waits, next) throw from env.toss_start, env.toss_vel and env.gravity, and a marker
1.1 m above its robot base: grey before any episode ended, then green / red for the last episode's outcome.

host="0.0.0.0" serves every network interface: anyone who can reach the port can watch and use the GUI. The
default is loopback; from another machine use an ssh tunnel (ssh -L 8080:localhost:8080 <host>).

Recording (`record=PATH.npz`): every drawn frame's body poses, variants, arcs and outcomes of the shown worlds, with
the object manifest, so `replay(PATH)` rebuilds the same scene (no physics) and plays it in the same viewer.
"""
from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import math
import os
import socket
import sys
import time

import numpy as np
import torch
import warp as wp

wp.config.quiet = True

import newton  # noqa: E402

ROOT = os.path.dirname(os.path.abspath(__file__))
ARC_SEGMENTS = 24  # line segments per drawn throw arc
GREY, GREEN, RED = (0.6, 0.6, 0.6), (0.1, 0.8, 0.2), (0.9, 0.15, 0.1)
ARC_FLYING, ARC_PLANNED = (1.0, 0.55, 0.0), (0.55, 0.55, 0.75)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (for tests and parallel runs)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def arc_points(start: np.ndarray, vel: np.ndarray, target: np.ndarray, gravity: np.ndarray,
               segments: int = ARC_SEGMENTS) -> np.ndarray:
    """(W, segments + 1, 3) points of each world's ballistic path, from its start to a little past its target."""
    horiz = np.linalg.norm((target - start)[:, :2], axis=-1)
    vh = np.maximum(np.linalg.norm(vel[:, :2], axis=-1), 1e-6)
    t_end = np.clip(1.15 * horiz / vh, 0.05, 3.0)  # s
    t = np.linspace(0.0, 1.0, segments + 1)[None, :, None] * t_end[:, None, None]  # (W, K+1, 1)
    return start[:, None] + vel[:, None] * t + 0.5 * gravity[:, None] * t**2


# ----------------------------------------------------------------------------------------------------------------------
# Outcomes of the shown worlds, kept on the device


class _Outcomes:
    """Last finished episode's outcome per shown world: -1 none yet, 0 failure, 1 success.

    With done/info from env.step the outcome is exact. Without them (a training loop calling update(env)) a world
    ended when it was in an episode and its episode step is back to 0, and it counts as caught when it had been held
    hold_steps - 1 steps at its last step before a time-out: what env.success() needs, up to a drop in that step.
    """

    def __init__(self, env, worlds: torch.Tensor):
        self.worlds = worlds
        self.value = torch.full((len(worlds),), -1, dtype=torch.int8, device=env.device)
        self._remember(env)

    def _remember(self, env):
        w = self.worlds
        self.prev_waiting = env.waiting[w].clone()
        self.prev_held = env.held_steps[w].clone()
        self.prev_step = env.episode_step[w].clone()

    def update(self, env, done=None, info=None):
        w = self.worlds
        if done is not None and info is not None:
            ended, success = done[w], info["success"][w]
        else:
            ended = ~self.prev_waiting & (env.episode_step[w] == 0)
            success = (self.prev_held >= env.hold_steps - 1) & (self.prev_step + 1 >= env.flight_and_hold_steps)
        self.value = torch.where(ended, success.to(torch.int8), self.value)
        self._remember(env)


# ----------------------------------------------------------------------------------------------------------------------
# Drawing on a ViewerViser (shared by the live viewer and replay)


class _Display:
    """A ViewerViser showing `worlds` of `model` on a grid, with arcs and outcome markers."""

    def __init__(self, model, worlds: list[int], host: str, port: int, spacing: float, label: str = "catch"):
        if host == "0.0.0.0":
            print(f"WARNING: the viewer listens on 0.0.0.0:{port}: anyone who can reach this machine can watch and "
                  f"use it. Prefer --host 127.0.0.1 with an ssh tunnel (ssh -L {port}:localhost:{port} <host>).",
                  file=sys.stderr)
        self.viewer = newton.viewer.ViewerViser(host=host, port=port, verbose=False, label=label)
        self.viewer.set_model(model)
        self.worlds = list(worlds)
        self.viewer.set_visible_worlds(self.worlds)
        self.viewer.set_world_offsets((spacing, spacing, 0.0))
        self.offsets = self.viewer.world_offsets.numpy()[self.worlds]  # (W, 3), m
        self._aim_camera()
        self.url = self.viewer.url
        self.frames_drawn, self.last_state = 0, None
        if host == "0.0.0.0":
            self.url = f"http://{socket.gethostname()}:{port} (or {self.viewer.url})"
        print(f"viewer: open {self.url}", flush=True)

    def _aim_camera(self):
        """Look at the grid of worlds from the side the throws come from (+x), above, a little to -y."""
        centre = self.offsets.mean(0) + np.array([0.5, 0.0, 0.4])
        extent = float(np.abs(self.offsets - self.offsets.mean(0)).max()) if len(self.offsets) > 1 else 0.0
        direction = np.array([-0.9, 1.5, -0.9])  # camera -> scene
        direction /= np.linalg.norm(direction)
        distance = 3.2 + 2.4 * extent
        right = np.cross(direction, (0.0, 0.0, 1.0))
        right /= np.linalg.norm(right)
        # aim a little right of the centre: the GUI panel covers the right third of the page
        pos = centre + 0.12 * distance * right - direction * distance
        pitch = math.degrees(math.asin(direction[2]))
        yaw = math.degrees(math.atan2(direction[1], direction[0]))
        self.viewer.set_camera(wp.vec3(*pos.tolist()), pitch=pitch, yaw=yaw)

    def variants_changed(self):
        self.viewer.notify_model_changed(newton.ModelFlags.SHAPE_TYPE_AND_SOURCE)

    def draw(self, t: float, state, arcs: np.ndarray, waiting: np.ndarray, outcome: np.ndarray) -> None:
        """arcs (W, K+1, 3) in each world's own frame; waiting (W,) bool; outcome (W,) int (-1, 0, 1)."""
        v = self.viewer
        v.begin_frame(t)
        v.log_state(state)
        pts = arcs + self.offsets[:, None]
        starts = pts[:, :-1].reshape(-1, 3).astype(np.float32)
        ends = pts[:, 1:].reshape(-1, 3).astype(np.float32)
        colours = np.where(waiting[:, None], np.array(ARC_PLANNED), np.array(ARC_FLYING))
        colours = np.repeat(colours, arcs.shape[1] - 1, axis=0).astype(np.float32)
        v.log_lines("/catch/arcs", wp.array(starts, dtype=wp.vec3), wp.array(ends, dtype=wp.vec3),
                    wp.array(colours, dtype=wp.vec3), width=0.02)
        marks = (self.offsets + np.array([0.0, 0.0, 1.1])).astype(np.float32)
        palette = np.array([GREY, RED, GREEN], dtype=np.float32)  # indexed by outcome + 1
        v.log_points("/catch/outcome", wp.array(marks, dtype=wp.vec3), 0.05,
                     wp.array(palette[outcome.astype(int) + 1], dtype=wp.vec3))
        v.end_frame()
        self.frames_drawn += 1
        self.last_state = state

    def close(self):
        self.viewer.close()


# ----------------------------------------------------------------------------------------------------------------------
# Recording


class Recorder:
    """Frames of the shown worlds, kept on the host and written as one .npz by save()."""

    def __init__(self, env, worlds: list[int], max_frames: int = 20000):
        self.worlds = list(worlds)
        self.max_frames = max_frames
        cfg = env.cfg
        import scene as scene_mod

        manifest = os.path.abspath(scene_mod.resolve_manifest(cfg.manifest))
        if manifest.startswith(ROOT + os.sep):
            manifest = os.path.relpath(manifest, ROOT)  # the recording still replays in another checkout
        self.meta = {"manifest": manifest, "split": cfg.split, "scales": list(cfg.object_scales),
                     "objects": list(env.object_names), "worlds": self.worlds,
                     "bodies_per_world": int(env.nb), "object_body": int(env.scene.body["object"])}
        self.frames = {k: [] for k in ("t", "body_q", "variant", "arcs", "waiting", "outcome")}
        self.warned = False

    def add(self, t: float, body_q: np.ndarray, variant: np.ndarray, arcs: np.ndarray, waiting: np.ndarray,
            outcome: np.ndarray) -> None:
        if len(self.frames["t"]) >= self.max_frames:
            if not self.warned:
                print(f"WARNING: recording stopped at {self.max_frames} frames", file=sys.stderr)
                self.warned = True
            return
        for k, v in (("t", t), ("body_q", body_q.astype(np.float32)), ("variant", variant.astype(np.int32)),
                     ("arcs", arcs.astype(np.float32)), ("waiting", waiting), ("outcome", outcome.astype(np.int8))):
            self.frames[k].append(v)

    def save(self, path: str) -> str:
        os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
        arrays = {k: np.stack(v) if v else np.zeros(0) for k, v in self.frames.items()}
        np.savez_compressed(path, meta=json.dumps(self.meta), **arrays)
        print(f"viewer: recorded {len(self.frames['t'])} frames to {path}", flush=True)
        return path


# ----------------------------------------------------------------------------------------------------------------------
# The live viewer


class Viewer:
    """See the module docstring. serve=False records without a server (record must then be given)."""

    def __init__(self, env, host: str = "127.0.0.1", port: int = 8080, worlds: int = 16, every: int = 2,
                 serve: bool = True, record: str | None = None, spacing: float = 3.5, max_fps: float = 30.0):
        if not serve and not record:
            raise ValueError("Viewer(serve=False) needs record=PATH")
        self.every, self.min_dt = max(1, int(every)), 1.0 / max_fps if max_fps else 0.0
        self.shown = list(range(min(int(worlds), env.num_envs)))
        self.index = torch.tensor(self.shown, device=env.device)
        self.outcomes = _Outcomes(env, self.index)
        self.display = _Display(env.scene.model, self.shown, host, port, spacing) if serve else None
        self.url = self.display.url if self.display is not None else None
        self.record_path = record
        self.recorder = Recorder(env, self.shown) if record else None
        self.steps, self.last_draw, self.variants = 0, 0.0, None
        self.closed = False
        atexit.register(self.close)

    def update(self, env, done: torch.Tensor | None = None, info: dict | None = None) -> None:
        """Call once per env step, after env.step(); draws (and records) every `every` steps."""
        self.outcomes.update(env, done, info)
        self.steps += 1
        if self.steps % self.every:
            return
        now = time.time()
        send = self.display is not None and now - self.last_draw >= self.min_dt
        if not send and self.recorder is None:
            return
        w = self.index
        # the one host copy of a drawn frame
        start, vel, target, grav = (x[w].cpu().numpy() for x in (env.toss_start, env.toss_vel, env.toss_target,
                                                                  env.gravity))
        waiting = env.waiting[w].cpu().numpy()
        outcome = self.outcomes.value.cpu().numpy()
        variants = env.variant[w].cpu().numpy()
        arcs = arc_points(start, vel, target, grav)
        t = env.t * env.control_dt
        if self.recorder is not None:
            self.recorder.add(t, env.body_q[w].cpu().numpy(), variants, arcs, waiting, outcome)
        if send:
            # Warp work of the viewer goes on torch's stream, which env.step() left after the physics
            scope = (wp.ScopedStream(wp.stream_from_torch(torch.cuda.current_stream(env.device)))
                     if env.device.type == "cuda" else contextlib.nullcontext())
            with scope:
                if self.variants is not None and not np.array_equal(variants, self.variants):
                    self.display.variants_changed()
                self.variants = variants
                self.display.draw(t, env.physics.state_0, arcs, waiting, outcome)
            self.last_draw = now

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.recorder is not None:
            self.recorder.save(self.record_path)
        if self.display is not None:
            self.display.close()


def attach(env, cfg=None, **overrides) -> Viewer:
    """The training scripts' --view hook: a Viewer from cfg.view_host / view_port / view_worlds / view_every (when
    cfg has them) and keyword overrides. Call its .update(env[, done, info]) once per env step."""
    kw = {"host": getattr(cfg, "view_host", "127.0.0.1"), "port": getattr(cfg, "view_port", 8080),
          "worlds": getattr(cfg, "view_worlds", 16), "every": getattr(cfg, "view_every", 2)}
    kw.update(overrides)
    return Viewer(env, **kw)


# ----------------------------------------------------------------------------------------------------------------------
# Replay


def load_recording(path: str) -> tuple[dict, dict]:
    if not os.path.isfile(path):
        raise FileNotFoundError(f"recording {path!r} not found (write one with evaluate.py --record {path})")
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        frames = {k: z[k] for k in z.files if k != "meta"}
    return meta, frames


def replay(path: str, host: str = "127.0.0.1", port: int = 8080, loops: int | None = None, realtime: bool = True,
           spacing: float = 3.5, device: str | None = None) -> _Display:
    """Play a Recorder file in the viewer: rebuilds the recorded worlds' scene (no physics) and shows the frames,
    `loops` times (None: until Ctrl-C). Returns the display (still serving) when loops is given."""
    import scene as scene_mod

    meta, frames = load_recording(path)
    manifest = meta["manifest"] if os.path.isabs(meta["manifest"]) else os.path.join(ROOT, meta["manifest"])
    objects, base_dir = scene_mod.load_objects(manifest, None if meta["split"] == "all" else meta["split"])
    names = [o["name"] for o in objects]
    if names != meta["objects"]:
        raise ValueError(f"recording {path!r} was made with objects {meta['objects']}, manifest {manifest} now has "
                         f"{names}")
    W = len(meta["worlds"])
    sc = scene_mod.build_scene(W, objects, tuple(meta["scales"]), base_dir=base_dir, device=device or "cpu")
    model = sc.model
    if sc.bodies_per_world != meta["bodies_per_world"]:
        raise ValueError(f"recording {path!r}: {meta['bodies_per_world']} bodies per world, the scene now has "
                         f"{sc.bodies_per_world} (the robot model changed)")
    state = model.state()
    object_bodies = wp.array((np.arange(W) * sc.bodies_per_world + meta["object_body"]).astype(np.int32),
                             dtype=wp.int32, device=model.device)
    display = _Display(model, list(range(W)), host, port, spacing, label="catch replay")
    n = len(frames["t"])
    if n == 0:
        print(f"viewer: {path} holds no frames", file=sys.stderr)
        return display
    dt = float(np.median(np.diff(frames["t"]))) if n > 1 else 0.04
    print(f"viewer: replaying {n} frames of {W} worlds ({n * dt:.1f} s)" + (" until Ctrl-C" if loops is None else ""),
          flush=True)
    variants, loop = None, 0
    try:
        while loops is None or loop < loops:
            for f in range(n):
                while display.viewer.is_paused() and loops is None:
                    display.viewer.begin_frame(display.viewer.time)  # keeps the GUI responsive while paused
                    display.viewer.end_frame()
                    time.sleep(0.05)
                t0 = time.time()
                if variants is None or not np.array_equal(frames["variant"][f], variants):
                    variants = frames["variant"][f]
                    model.select_body_variants(wp.array(variants.astype(np.int32), dtype=wp.int32,
                                                        device=model.device), bodies=object_bodies)
                    display.variants_changed()
                state.body_q.assign(frames["body_q"][f].reshape(-1, 7))
                display.draw(float(frames["t"][f]), state, frames["arcs"][f], frames["waiting"][f].astype(bool),
                             frames["outcome"][f])
                if realtime:
                    time.sleep(max(0.0, dt - (time.time() - t0)))
            loop += 1
    except KeyboardInterrupt:
        pass
    if loops is None:
        display.close()
    return display


# ----------------------------------------------------------------------------------------------------------------------
# Command line


def demo(worlds: int = 4, host: str = "127.0.0.1", port: int = 8080, steps: int | None = None,
         record: str | None = None, device: str | None = None) -> None:
    """A few worlds of the project's objects with an open, still hand: throws, arcs, outcomes."""
    from env import CatchEnv, CatchEnvCfg
    device = device or ("cuda:0" if torch.cuda.is_available() else "cpu")
    env = CatchEnv(worlds, device, CatchEnvCfg(throw_curriculum=False, object_curriculum=False))
    env.reset()
    v = Viewer(env, host=host, port=port, worlds=worlds, record=record, every=1)
    actions = torch.zeros(worlds, env.num_actions, device=env.device)
    step = 0
    try:
        while steps is None or step < steps:
            t0 = time.time()
            _, _, done, info = env.step(actions)
            v.update(env, done, info)
            time.sleep(max(0.0, env.control_dt - (time.time() - t0)))
            step += 1
    except KeyboardInterrupt:
        pass
    v.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--replay", metavar="FILE", help="play a recording (.npz from evaluate.py --record)")
    p.add_argument("--demo", action="store_true", help="live demo: a few worlds with an open hand")
    p.add_argument("--worlds", type=int, default=4, help="worlds of the demo")
    p.add_argument("--steps", type=int, default=None, help="demo length in env steps (default: until Ctrl-C)")
    p.add_argument("--record", metavar="FILE", help="record the demo to this .npz")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--device", default=None)
    args = p.parse_args(argv)
    if args.replay:
        replay(args.replay, args.host, args.port)
    elif args.demo:
        demo(args.worlds, args.host, args.port, args.steps, args.record, args.device)
    else:
        p.print_help()
    return 0


if __name__ == "__main__":
    sys.exit(main())
