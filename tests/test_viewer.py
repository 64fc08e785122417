"""viewer.py: the viser page renders in headless Chromium without console errors; recording, replay, outcomes.

Chromium is driven through the DevTools protocol (websockets), which tells console errors and uncaught exceptions
from warnings; a plain `--screenshot` run logs every console level alike. Install it with `apt-get install -y
chromium`; without /usr/bin/chromium the page test is skipped. CATCH_VIEWER_PNG=docs/viewer.png keeps a screenshot.
Run: python -m pytest tests/test_viewer.py -q
"""
import base64
import dataclasses
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import evaluate as ev  # noqa: E402
import viewer  # noqa: E402
from test_env import write_user_manifest  # noqa: E402
from test_evaluate import closing_hand, replay_tosses  # noqa: E402

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
NUM_WORLDS = 4


@pytest.fixture(scope="module")
def view_env(tmp_path_factory):
    from env import CatchEnv, CatchEnvCfg

    manifest = write_user_manifest(tmp_path_factory.mktemp("view_objects"))
    cfg = CatchEnvCfg(manifest=manifest, object_scales=(1.0,), seed=2, throw_curriculum=False,
                      object_curriculum=False)
    env = CatchEnv(NUM_WORLDS, "cpu", cfg)
    return env


@pytest.fixture
def env(view_env, tmp_path):
    """Two benchmark throws and two lobs into the palm, replayed; config restored afterwards."""
    saved = dataclasses.replace(view_env.cfg)
    replay_tosses(view_env, tmp_path)
    yield view_env
    view_env.cfg = saved
    view_env.toss_list = None


def run(env, v, steps, policy, with_info=True):
    ev.prepare_replay(env)
    obs = env.reset()
    starts = torch.ones(env.num_envs, dtype=torch.bool)
    for i in range(steps):
        obs, _, done, info = env.step(policy(obs, env, starts))
        starts = done
        if v is not None:
            v.update(env, done, info) if with_info else v.update(env)


def chromium_snapshot(url: str, width: int = 1024, height: int = 768, timeout_s: float = 40.0,
                      settle_s: float = 4.0, accept=None) -> tuple[np.ndarray, list[str]]:
    """Open url in headless Chromium over the DevTools protocol; returns (RGB screenshot, console errors and
    uncaught exceptions). Screenshots are retaken until accept(image) holds or the time is up."""
    from PIL import Image
    from websockets.sync.client import connect

    profile = tempfile.mkdtemp(prefix="chromium-")
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--enable-unsafe-swiftshader", f"--user-data-dir={profile}", f"--window-size={width},{height}",
             "--remote-debugging-port=0"]
    proc = subprocess.Popen([CHROMIUM, *flags, "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        active = Path(profile) / "DevToolsActivePort"
        deadline = time.time() + 30
        while not (active.exists() and len(active.read_text().split()) >= 2):
            if time.time() > deadline or proc.poll() is not None:
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.1)
        port, path = active.read_text().split()[:2]
        errors, ids = [], iter(range(1, 10**6))
        with connect(f"ws://127.0.0.1:{port}{path}", max_size=None, open_timeout=20) as ws:
            def call(method, params=None, session=None):
                msg_id = next(ids)
                msg = {"id": msg_id, "method": method, "params": params or {}}
                if session:
                    msg["sessionId"] = session
                ws.send(json.dumps(msg))
                while True:
                    reply = json.loads(ws.recv(timeout=30))
                    if reply.get("id") == msg_id:
                        if "error" in reply:
                            raise RuntimeError(f"{method}: {reply['error']}")
                        return reply.get("result", {})
                    collect(reply)

            def collect(event):
                method, p = event.get("method"), event.get("params", {})
                if method == "Runtime.exceptionThrown":
                    d = p["exceptionDetails"]
                    errors.append("Uncaught " + d.get("exception", {}).get("description", d.get("text", "")))
                elif method == "Runtime.consoleAPICalled" and p.get("type") == "error":
                    errors.append("console.error: " + " ".join(str(a.get("value", a.get("description", "")))
                                                              for a in p.get("args", [])))
                elif method == "Log.entryAdded" and p["entry"].get("level") == "error":
                    errors.append(f"log {p['entry'].get('source')}: {p['entry'].get('text')}")

            target = call("Target.createTarget", {"url": "about:blank"})["targetId"]
            session = call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            for method in ("Runtime.enable", "Log.enable", "Page.enable"):
                call(method, session=session)
            call("Emulation.setDeviceMetricsOverride", {"width": width, "height": height, "deviceScaleFactor": 1,
                                                        "mobile": False}, session)
            call("Page.navigate", {"url": url}, session)
            start, image = time.time(), None
            while time.time() - start < timeout_s:
                try:
                    collect(json.loads(ws.recv(timeout=0.5)))
                except TimeoutError:
                    pass
                if time.time() - start < settle_s:
                    continue
                shot = call("Page.captureScreenshot", {"format": "png"}, session)["data"]
                image = np.asarray(Image.open(io.BytesIO(base64.b64decode(shot))).convert("RGB"))
                if accept is None or accept(image):
                    break
                settle_s += 2.0
            try:
                call("Browser.close")
            except Exception:
                pass
        return image, errors
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        shutil.rmtree(profile, ignore_errors=True)


def colour_share(image: np.ndarray, rgb, tol: int = 40) -> float:
    return float((np.abs(image.astype(int) - np.array(rgb)).max(-1) < tol).mean())


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")
def test_viewer_page_renders_in_headless_chromium(env, tmp_path, capsys):
    port = viewer.free_port()
    v = viewer.Viewer(env, host="127.0.0.1", port=port, worlds=NUM_WORLDS, every=1, max_fps=0,
                      record=str(tmp_path / "rec.npz"))
    assert v.url == f"http://127.0.0.1:{port}"
    assert f"viewer: open http://127.0.0.1:{port}" in capsys.readouterr().out
    run(env, v, env.max_episode_steps + 10, closing_hand(env))  # every world finishes one episode
    outcome = v.outcomes.value.tolist()
    assert -1 not in outcome and 1 in outcome, outcome  # the palm lobs are caught, markers turn green

    def drawn(img):  # the arcs (orange) and a success marker (green) are on the page, not just an empty grid
        return img.std() > 10 and colour_share(img, (255, 140, 0)) > 1e-4 and colour_share(img, (26, 204, 51)) > 1e-5

    image, errors = chromium_snapshot(v.url, accept=drawn)
    v.close()
    from PIL import Image
    Image.fromarray(image).save(tmp_path / "viewer.png")
    if os.environ.get("CATCH_VIEWER_PNG"):
        Image.fromarray(image).save(os.environ["CATCH_VIEWER_PNG"])
    assert errors == [], errors
    assert image.shape == (768, 1024, 3) and image.std() > 10, "blank page"
    assert drawn(image), "the scene (throw arcs, outcome markers) did not render"
    rec = np.load(tmp_path / "rec.npz")
    assert rec["body_q"].shape == (env.max_episode_steps + 10, NUM_WORLDS, env.nb, 7)
    assert rec["outcome"][-1].tolist() == outcome


def test_recording_replays_in_the_viewer(env, tmp_path):
    path = str(tmp_path / "episodes.npz")
    rec = viewer.Viewer(env, worlds=2, every=2, serve=False, record=path)
    run(env, rec, 40, closing_hand(env), with_info=False)
    rec.close()
    meta, frames = viewer.load_recording(path)
    assert meta["worlds"] == [0, 1] and len(frames["t"]) == 20
    port = viewer.free_port()
    display = viewer.replay(path, port=port, loops=1, realtime=False)
    try:
        page = urllib.request.urlopen(display.url, timeout=10).read().decode()
        assert "<html" in page.lower()
        # every frame was drawn, the scene ending in the recorded last one
        assert display.frames_drawn == len(frames["t"])
        assert np.allclose(display.last_state.body_q.numpy().reshape(2, -1, 7), frames["body_q"][-1], atol=1e-6)
    finally:
        display.close()


def test_outcomes_without_info_match_the_env(env):
    """A training loop calls update(env) alone: its inferred outcomes equal those from done/info."""
    idx = torch.arange(NUM_WORLDS)
    exact, inferred = viewer._Outcomes(env, idx), viewer._Outcomes(env, idx)
    obs = env.reset()
    exact._remember(env), inferred._remember(env)
    policy, starts, seen = closing_hand(env), torch.ones(NUM_WORLDS, dtype=torch.bool), []
    for _ in range(env.max_episode_steps + 10):
        obs, _, done, info = env.step(policy(obs, env, starts))
        starts = done
        exact.update(env, done, info)
        inferred.update(env)
        assert torch.equal(exact.value, inferred.value)
        seen += exact.value.tolist()
    assert 0 in seen and 1 in seen


def test_open_to_the_network_warns(monkeypatch, capsys):
    class FakeViser:
        def __init__(self, **kw):
            self.kw, self.url = kw, f"http://localhost:{kw['port']}"

        def set_model(self, model):
            pass

        def set_visible_worlds(self, worlds):
            self.n = len(list(worlds))

        def set_world_offsets(self, spacing):
            import warp as wp
            self.world_offsets = wp.array(np.zeros((self.n, 3), np.float32), dtype=wp.vec3)

        def set_camera(self, pos, pitch=None, yaw=None):
            pass

    monkeypatch.setattr(viewer.newton.viewer, "ViewerViser", FakeViser)
    d = viewer._Display(None, [0, 1], "0.0.0.0", 8123, 2.5)
    assert d.viewer.kw["host"] == "0.0.0.0"
    err = capsys.readouterr().err
    assert "WARNING" in err and "0.0.0.0:8123" in err and "ssh -L" in err
    viewer._Display(None, [0], "127.0.0.1", 8124, 2.5)
    assert "WARNING" not in capsys.readouterr().err


def test_attach_reads_the_training_cfg(env):
    @dataclasses.dataclass
    class Cfg:
        view: bool = True
        view_port: int = 0

    cfg = Cfg(view_port=viewer.free_port())
    v = viewer.attach(env, cfg, worlds=2)
    try:
        assert v.url.endswith(f":{cfg.view_port}") and v.shown == [0, 1] and v.every == 2
        run(env, v, 4, closing_hand(env), with_info=False)
        assert v.steps == 4
    finally:
        v.close()
