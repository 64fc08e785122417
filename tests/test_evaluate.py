"""evaluate.py on the real simulator (CPU): toss replays, the failure taxonomy, the report, checkpoints, video.

One 4-world env of a user's two-object manifest (tests/test_env.py's ball and box, two scales) serves the module;
the CLI test builds its own 2-world env through evaluate.main, as a user would.
Run: python -m pytest tests/test_evaluate.py -q
"""
import dataclasses
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import evaluate as ev  # noqa: E402
import scene  # noqa: E402
from models import ActorCritic, ActorCriticCfg, CheckpointError, save_checkpoint  # noqa: E402
from test_env import write_user_manifest  # noqa: E402

NUM_WORLDS = 4
SCALES = (1.0, 1.3)
TINY_MODEL = ActorCriticCfg(rnn_hidden=16, mlp_hidden=(32,), critic_rnn_hidden=16, critic_mlp_hidden=(32,))
# the arm folded back: hand and forearm behind the base, far from every throw (as in tests/test_env.py)
ARM_AWAY = (math.pi, -1.2, -0.3, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def manifest(tmp_path_factory):
    return write_user_manifest(tmp_path_factory.mktemp("eval_objects"))


@pytest.fixture(scope="module")
def ev_env(manifest):
    from env import CatchEnv, CatchEnvCfg

    cfg = CatchEnvCfg(manifest=manifest, object_scales=SCALES, seed=3, throw_curriculum=False,
                      object_curriculum=False, object_order="cycle")  # as evaluate.make_env_cfg builds it
    return CatchEnv(NUM_WORLDS, "cpu", cfg)


@pytest.fixture
def env(ev_env):
    """The module env with its config and replay mode restored after each test."""
    saved = dataclasses.replace(ev_env.cfg)
    yield ev_env
    ev_env.cfg = saved
    ev_env.toss_list = None


def open_hand(env):
    """Never closes the hand; the arm holds its start pose."""
    a = torch.zeros(env.num_envs, env.num_actions)
    a[:, 6:] = env.hand_action_for(scene.HAND_OPEN)
    return lambda obs, env, starts: a


def closing_hand(env):
    """Closes the fingers once the object is within 9 cm of the palm centre (tests/test_env.py's catcher)."""
    open_a = env.hand_action_for(scene.HAND_OPEN)
    closed_a = env.hand_action_for(scene.HAND_CLOSED)

    def policy(obs, env, starts):
        palm_pos, _, _, obj_pos, _, _ = env.frames()
        near = ((obj_pos - palm_pos).norm(dim=-1) < 0.09) & ~env.waiting
        a = torch.zeros(env.num_envs, env.num_actions)
        a[:, 6:] = torch.where(near.unsqueeze(-1), closed_a, open_a)
        return a
    return policy


def replay_tosses(env, tmp_path) -> str:
    """Two of the committed benchmark throws (objects renamed to this manifest's) and two slow lobs into the palm
    of the underhand start pose, as a toss file put into the env's replay mode."""
    from env import BENCHMARK_TOSSES, load_tosses

    with open(BENCHMARK_TOSSES) as f:
        bench = json.load(f)["tosses"]
    tosses = [dict(bench[i], object=name) for i, name in ((0, "my_ball"), (3, "my_box"))]
    env.cfg.noise_start_pose = 0.0
    env.cfg.overhand_share = 0.0
    env._begin_wait(torch.ones(env.num_envs, dtype=torch.bool))  # every robot at its underhand start pose
    palm_pos = env.frames()[0][0]
    target = palm_pos + torch.tensor([0.0, 0.0, 0.06])
    start = target + torch.tensor([0.45, 0.0, 0.25])
    flight = 0.45
    vel = (target - start - 0.5 * torch.tensor([0.0, 0.0, -9.81]) * flight**2) / flight
    for _ in range(2):
        tosses.append({"object": "my_ball", "scale": 1.0, "mode": "underhand", "start": start.tolist(),
                       "velocity": vel.tolist(), "spin": [0, 0, 0], "target": target.tolist()})
    path = tmp_path / "tosses.json"
    path.write_text(json.dumps({"tosses": tosses}))
    env.toss_list = load_tosses(str(path), env.object_names, env.cfg.object_scales)
    env.cfg.toss_file = str(path)
    return str(path)


class LaunchRecorder:
    """Wraps a policy; keeps the launched objects' poses and velocities seen at the first step after reset."""

    def __init__(self, policy):
        self.policy, self.launch = policy, None

    def __call__(self, obs, env, starts):
        if self.launch is None:
            obj = env.scene.body["object"]
            self.launch = torch.cat([env.body_q[:, obj], env.qd[:, 22:28]], -1).clone()
        return self.policy(obs, env, starts)


def test_toss_file_replays_identically(env, tmp_path):
    replay_tosses(env, tmp_path)
    first = LaunchRecorder(closing_hand(env))
    rec_a, health_a = ev.run_tosses(first, env)
    # disturb every piece of state a replay could inherit: random throws, gravity, RNG, action history
    tl, env.toss_list = env.toss_list, None
    env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        env.step(torch.rand(env.num_envs, env.num_actions, generator=gen) * 2 - 1)
    env.toss_list = tl
    second = LaunchRecorder(closing_hand(env))
    rec_b, health_b = ev.run_tosses(second, env)

    assert torch.equal(first.launch, second.launch)
    # and they are the file's throws: its start points and velocities (the env starts half a gravity step early)
    assert torch.allclose(first.launch[:, :3], tl["start"], atol=1e-5)
    g_dt = 0.5 * torch.tensor([0.0, 0.0, -9.81]) * env.cfg.physics_dt
    assert torch.allclose(first.launch[:, 7:10], tl["velocity"] - g_dt, atol=1e-4)
    assert health_a["unfinished"] == health_b["unfinished"] == 0
    assert list(rec_a["world"]) == list(range(NUM_WORLDS))
    # what the report bins by: the palm lobs aim 6 cm above the palm centre and take 0.45 s to get there
    assert rec_a["reach"][2:] == pytest.approx([0.06, 0.06], abs=0.005)
    assert rec_a["flight"][2:] == pytest.approx([0.45, 0.45], abs=0.01)
    for k in rec_a:
        assert np.array_equal(rec_a[k], rec_b[k], equal_nan=rec_a[k].dtype.kind == "f"), k
    outcome = ev.classify(rec_a, env.hold_steps)
    assert outcome[2:].tolist().count("success") >= 1, outcome  # the palm lobs: the scripted catcher gets one
    table = ev.benchmark_table(rec_a, env.object_names, env.hold_steps, NUM_WORLDS)
    assert [r["outcome"] for r in table["tosses"]] == outcome.tolist()
    assert table["tosses"][0]["object"] == "my_ball" and table["tosses"][0]["speed"] == pytest.approx(
        float(tl["velocity"][0].norm()), abs=1e-3)


def test_obs_fields_read_back_what_the_env_holds(env):
    obs = env.reset()
    for _ in range(12):  # past the longest latency: every world's policy view is of a thrown object
        obs, *_ = env.step(torch.zeros(env.num_envs, env.num_actions))
    critic = obs["critic"]  # the same layout, noise-free and undelayed
    palm_pos, _, _, obj_pos, _, _ = env.frames()
    assert torch.allclose(env.obs_field(critic, "obj_minus_palm"), obj_pos - palm_pos, atol=1e-5)
    assert torch.allclose(env.obs_field(critic, "obj_vel"), env.qd[:, 22:25], atol=1e-5)
    assert torch.allclose(env.obs_field(critic, "obs_latency_s")[:, 0], env.obs_latency.float() * env.control_dt)
    assert torch.equal(env.obs_field(obs["policy"], "mode")[:, 0], env.mode)


def test_scripted_baseline_catches_the_palm_lobs_from_delayed_observations(env, tmp_path):
    replay_tosses(env, tmp_path)
    palm_pos, palm_normal, tip_pos, *_ = env.frames()  # the start pose, hand open
    start_opening = (tip_pos - palm_pos.unsqueeze(1)).norm(dim=-1).mean(-1).cpu().numpy()
    assert env.obs_latency.min() >= 1  # the script must carry its view forward, not read the present
    rec, health = ev.run_tosses(ev.ScriptedCatcher(), env)
    outcome = ev.classify(rec, env.hold_steps)
    assert health["unfinished"] == 0
    assert outcome[2:].tolist() == ["success", "success"], outcome  # the two lobs into the palm
    # they meet the still palm at their arrival speed: 1 m/s across, 2.76 m/s falling after the 0.45 s flight
    arrival = math.hypot(1.0, 2.76)
    assert rec["impact_speed"][2:] == pytest.approx([arrival, arrival], rel=0.08), rec["impact_speed"]  # 2.82 measured
    assert (rec["palm_speed_at_touch"][2:] < 0.05).all() and not rec["first_touch_outer"][2:].any()
    # and at the angle of that arrival velocity to the start pose's palm normal
    arrival_vel = torch.tensor([-1.0, 0.0, -2.76])
    off_normal = math.degrees(math.acos(float(-(arrival_vel @ palm_normal[2].cpu()) / arrival_vel.norm())))
    assert rec["impact_angle"][2:] == pytest.approx([off_normal, off_normal], abs=4.0), (rec["impact_angle"], off_normal)
    # the script closes the hand only once the ball is near: at the touch it is still about as open as it started
    assert (abs(rec["tips_palm_at_touch"][2:] - start_opening[2:]) < 0.03).all(), (rec["tips_palm_at_touch"], start_opening)
    rec_open, _ = ev.run_tosses(open_hand(env), env)
    assert not rec_open["success"][2:].any()  # an open hand lets them go


def test_close_on_arrival_closes_a_policys_open_hand_when_the_object_arrives(env, tmp_path, capsys):
    """--close-on-arrival (a diagnosis): the policy's own actions until the object, as the policy observes it, arrives
    near the palm; the closed hand from then on. An open hand that lets the palm lobs go then keeps them."""
    replay_tosses(env, tmp_path)
    inner = open_hand(env)
    seen = []

    class Watching:  # the open hand, recording what it asked for and what the wrapper made of it
        path = "(open hand)"

        def __call__(self, obs, env, starts):
            a = inner(obs, env, starts)
            seen.append([a.clone()])
            return a

    closing = ev.ClosingHand(Watching(), 0.15)
    assert closing.path == "(open hand)"  # the wrapped policy's attributes

    def recording(obs, env, starts):
        a = closing(obs, env, starts)
        seen[-1].append(a)
        return a

    rec, health = ev.run_tosses(recording, env)
    assert health["unfinished"] == 0
    assert ev.classify(rec, env.hold_steps)[2:].tolist() == ["success", "success"]  # the lobs the open hand drops
    asked = torch.stack([s[0] for s in seen])  # (T, N, A)
    done = torch.stack([s[1] for s in seen])
    assert torch.equal(done[:, :, :6], asked[:, :, :6])  # the arm is always the policy's
    closed_a = env.hand_action_for(scene.HAND_CLOSED)
    replaced = (done[:, :, 6:] != asked[:, :, 6:]).any(-1)  # (T, N)
    assert torch.equal(done[:, :, 6:][replaced], closed_a.expand(int(replaced.sum()), -1))  # replaced: closed
    assert not replaced[0].any()  # nothing has arrived at the first step
    assert replaced[:, 2:].any(0).all()  # the lobs' worlds closed on the arrival
    for bad in (["--close-on-arrival", "0"], ["--close-on-arrival", "0.1", "--policy", "scripted"]):
        assert ev.main(bad + ["--device", "cpu"]) == 2
        assert "--close-on-arrival is a distance in m" in capsys.readouterr().err


def test_never_closing_hand_is_zero_with_missed_or_ricochet_failures(env, monkeypatch, tmp_path):
    monkeypatch.setattr(env, "arm_home_underhand", torch.tensor(ARM_AWAY))
    monkeypatch.setattr(env, "arm_home_overhand", torch.tensor(ARM_AWAY))
    k = 6
    res = ev.evaluate(open_hand(env), env, episodes_per_object=k, progress=False)
    n = res["episodes"]
    assert res["success_rate"] == 0.0 and res["successes"] == 0
    assert res["success_ci95"][0] == 0.0 and 0 < res["success_ci95"][1] < 0.3
    per_object = [e["episodes"] for e in res["per_object"].values()]
    # counted by launch: the first k tosses thrown of every object, no more
    assert per_object == [k] * len(per_object), per_object
    for table in ("per_object", "per_speed", "per_scale", "per_mode", "per_world_episode"):
        assert sum(e["episodes"] for e in res[table].values()) == n, table
        assert sum(e["successes"] for e in res[table].values()) == 0, table
    rec = res["_records"]
    # each world's first episode (thrown at the reset, no wait) is told from its later ones: every world's first
    # counts here (k tosses of each object take several rounds of these few worlds), and once
    first = rec["world_episode"] == 0
    assert sorted(rec["world"][first]) == list(range(env.num_envs))
    assert res["per_world_episode"]["first"]["episodes"] == env.num_envs < n
    for w in range(env.num_envs):  # a world's episodes, in the order they ended, are its 1st, 2nd, ... launched
        assert (np.diff(rec["world_episode"][rec["world"] == w]) > 0).all(), w
    f = res["failures"]
    assert f["total"] == n
    assert f["missed"]["count"] + f["ricochet"]["count"] == n, f
    assert f["slipped"]["count"] == f["dropped_during_hold"]["count"] == 0
    # the classes agree with the tracked histories
    rec, outcome = res["_records"], res["_outcome"]
    assert not rec["touched"][outcome == "missed"].any()
    assert rec["touched"][outcome == "ricochet"].all()
    assert not rec["in_hand"].any() and (rec["min_dist"] > env.cfg.hold_radius).all()
    # a first touch is measured exactly when there was one
    assert np.isfinite(rec["impact_speed"][rec["touched"]]).all() and np.isnan(rec["impact_speed"][~rec["touched"]]).all()
    assert sum(e["episodes"] for e in res["first_touch"].values()) == int(rec["touched"].sum())
    per_mode = res["outcome_per_mode"]  # the same outcomes split by throw mode
    assert {m: e["episodes"] for m, e in per_mode.items()} == {m: e["episodes"] for m, e in res["per_mode"].items()}
    for name in ("missed", "ricochet", "slipped"):
        assert sum(e[name]["count"] for e in per_mode.values()) == f[name]["count"], name
    assert all(e["success"]["count"] == 0 for e in per_mode.values())
    assert (rec["speed"] >= env.cfg.speed[0] - 1e-3).all() and (rec["speed"] <= env.cfg.speed[1] + 1e-3).all()
    assert res["health"]["nonfinite_obs"] == res["health"]["nonfinite_actions"] == 0
    assert ev.self_test(res) == []

    # the report
    paths = ev.write_report({**res, "meta": {**res["meta"], "command": "pytest", "device_name": "cpu",
                                             "date": "today", "git_commit": "", "checkpoint": "-",
                                             "policy": "scripted", "seed": 0}}, str(tmp_path / "train"))
    written = json.loads((tmp_path / "train" / "results.json").read_text())
    assert written["success_rate"] == 0.0
    assert {"per_object", "per_speed", "per_scale", "per_mode", "failures", "saves", "force_closure",
            "health", "meta"} <= set(written)
    assert list(written["per_speed"]) == ["0.5-2", "2-4", "4-6", "6-8", "8-10"]
    assert list(written["per_scale"]) == ["1", "1.3"]
    assert not any(k.startswith("_") for k in written)
    md = (tmp_path / "train" / "results.md").read_text()
    assert "## Failure taxonomy" in md and "[0.0," in md and "## Outcomes per throw mode" in md
    for name in ("success_vs_speed.png", "success_per_object.png", "failures.png"):
        assert (tmp_path / "train" / name).stat().st_size > 5000, name
    assert len(paths) == 5
    # every plot can be redrawn from results.json alone (a GPU run may bring back only the JSON)
    os.makedirs(tmp_path / "replot")
    redrawn = ev.make_plots(written, str(tmp_path / "replot"))
    assert [os.path.basename(p) for p in redrawn] == ["success_vs_speed.png", "success_per_object.png", "failures.png"]
    assert written["per_object_outcomes"] == res["per_object_outcomes"]


def test_a_warm_up_leaves_each_worlds_first_episode_out_of_the_count(env):
    """--warmup-episodes 1: the episode thrown at the reset is played, not counted, and takes no object's quota;
    the count is then of episodes that follow another in their world, as training's do. The health lists the share
    of the policy's action means past the env's clamp, per group: read from its means, not from the clamped actions
    it hands the env (one hand column of sixteen pushed past it here)."""
    k = 2
    mean = open_hand(env)(None, env, None).clone()
    mean[:, 6] = 1.5  # past the clamp: the env applies 1

    class ClampedMeans:  # as evaluate's teacher and student policies: the means kept, the clamped action returned
        def __call__(self, obs, env, starts):
            self.last_mean = mean
            return mean.clamp(-1.0, 1.0)
    res = ev.evaluate(ClampedMeans(), env, episodes_per_object=k, progress=False, warmup_episodes=1)
    hand_past = (mean[:, 6:].abs() > 1).float().mean().item()
    assert res["health"]["actions_past_bound"] == pytest.approx({"arm": 0.0, "hand": hand_past}) and hand_past >= 1 / 16
    rec = res["_records"]
    assert (rec["world_episode"] >= 1).all()
    assert res["per_world_episode"]["first"]["episodes"] == 0 and res["meta"]["warmup_episodes"] == 1
    assert [e["episodes"] for e in res["per_object"].values()] == [k] * len(env.object_names)
    with pytest.raises(ValueError, match="no warm-up"):
        ev.run_episodes(open_hand(env), env, first_only=True, warmup_episodes=1)


def test_wilson_interval():
    lo, hi = ev.wilson(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    assert ev.wilson(0, 20)[0] == 0.0 and ev.wilson(20, 20)[1] == pytest.approx(1.0)
    assert ev.wilson(0, 0) is None
    assert ev.speed_bin(np.array([0.3, 0.5, 1.99, 2.0, 5.0, 8.5, 12.0])).tolist() == [0, 0, 0, 1, 2, 4, 4]


def test_report_json_reads_back_the_same_and_lists_each_field_of_the_throws_on_one_line():
    # the shape of a report: nested tables, intervals, NaN where nothing was counted, a per-throw listing
    n = 600
    report = {"success_rate": 0.5, "success_ci95": [0.46, 0.54], "per_object": {"ball": {"episodes": 3, "ci95": None}},
              "health": {"nan": float("nan"), "empty": {}, "none": []},
              "benchmark": {"per_toss": [{"index": 0, "success": True}, {"index": 1, "success": False}]},
              "throws": {"speed": [round(0.01 * i, 4) for i in range(n)], "outcome": ["success", "slipped"] * (n // 2),
                         "success": [True] * n}}
    text = ev.report_json(report)
    assert json.dumps(json.loads(text)) == json.dumps(report)
    # one line per throw field, not one per throw (json.dump(indent=1): 1,800 lines for these three)
    assert len(text.splitlines()) < 40
    assert '"speed": [0.0, 0.01,' in text


def tiny_checkpoint(env, path, **model_overrides):
    agent = ActorCritic(env.obs_dims, env.num_actions, dataclasses.replace(TINY_MODEL, **model_overrides))
    from train_teacher import CHECKPOINT_FORMAT
    save_checkpoint(path, {"format": CHECKPOINT_FORMAT, "agent": agent.state_dict(), "model": agent.describe()})
    return agent


def test_checkpoint_loading_and_clear_errors(env, tmp_path, capsys, monkeypatch):
    good = tmp_path / "good.pt"
    tiny_checkpoint(env, good)
    policy = ev.load_teacher(str(good), "cpu")
    policy.check_env(env)
    obs = env.reset()
    starts = torch.ones(env.num_envs, dtype=torch.bool)
    a1 = policy(obs, env, starts)
    a2 = policy(obs, env, starts)  # state reset at starts: the same first action again
    assert torch.equal(a1, a2) and a1.shape == (env.num_envs, env.num_actions) and a1.abs().max() <= 1.0

    # another observation layout: caught at check_env, naming the dims
    other = {k: v + 3 for k, v in env.obs_dims.items()}
    agent = ActorCritic(other, env.num_actions, TINY_MODEL)
    from train_teacher import CHECKPOINT_FORMAT
    save_checkpoint(tmp_path / "dims.pt", {"format": CHECKPOINT_FORMAT, "agent": agent.state_dict(),
                                           "model": agent.describe()})
    with pytest.raises(CheckpointError, match="observation"):
        ev.load_teacher(str(tmp_path / "dims.pt"), "cpu").check_env(env)
    # weights of another size than the description says: a shape error from load_state_checked
    payload = torch.load(good, weights_only=True)
    payload["model"]["cfg"]["rnn_hidden"] = 24
    save_checkpoint(tmp_path / "shape.pt", payload)
    with pytest.raises(CheckpointError, match="shape"):
        ev.load_teacher(str(tmp_path / "shape.pt"), "cpu")

    # the CLI: one line on stderr, exit code 2, before any env is built
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    monkeypatch.chdir(tmp_path)  # no checkpoints/teacher.pt here
    for argv, expect in ((["--episodes-per-object", "1"], "checkpoints/teacher.pt' does not exist: train one with"),
                         (["--checkpoint", "junk.pt"], "junk.pt"),
                         (["--checkpoint", "shape.pt"], "shape"),
                         (["--policy", "student", "--checkpoint", "good.pt"], "student")):
        assert ev.main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert expect in err and "\n" not in err, err


def test_a_teacher_is_evaluated_in_the_start_pose_action_space_and_physics_step_it_was_trained_in(env, tmp_path,
                                                                                                 monkeypatch):
    agent = ActorCritic(env.obs_dims, env.num_actions, TINY_MODEL)
    from train_teacher import CHECKPOINT_FORMAT
    args = ev.EvalArgs()
    for saved_env, expect in (({"seed": 0}, "palm_down"),  # written before the field existed: palm-down runs
                              ({"seed": 0, "overhand_pose": "palm_forward"}, "palm_forward"),
                              ({"seed": 0, "overhand_pose": "palm_down"}, "palm_down")):
        save_checkpoint(tmp_path / "t.pt", {"format": CHECKPOINT_FORMAT, "agent": agent.state_dict(),
                                            "model": agent.describe(), "config": {"env": saved_env}})
        policy = ev.load_teacher(str(tmp_path / "t.pt"), "cpu")
        assert ev.make_env_cfg(args, "train", policy=policy).overhand_pose == expect, saved_env
        assert ev.make_env_cfg(args, "train", policy=policy).arm_action == "joint"
    save_checkpoint(tmp_path / "t.pt", {"format": CHECKPOINT_FORMAT, "agent": agent.state_dict(), "model": agent.describe(),
                                        "config": {"env": {"arm_action": "palm", "palm_speed": 0.8}}})
    cfg = ev.make_env_cfg(args, "train", policy=ev.load_teacher(str(tmp_path / "t.pt"), "cpu"))
    assert (cfg.arm_action, cfg.palm_speed) == ("palm", 0.8)  # its actions mean what they meant in training
    from env import CatchEnvCfg
    today = (CatchEnvCfg.physics_dt, CatchEnvCfg.substeps)
    assert (cfg.physics_dt, cfg.substeps) == today  # it saved no physics step: today's
    # a teacher that learned at 8 x 2.5 ms (updates 1-1080 of the committed one did, before 6 x 3.33 ms became the
    # default) is evaluated as it learned, not at today's step
    save_checkpoint(tmp_path / "t.pt", {"format": CHECKPOINT_FORMAT, "agent": agent.state_dict(), "model": agent.describe(),
                                        "config": {"env": {"physics_dt": 0.0025, "substeps": 8}}})
    cfg = ev.make_env_cfg(args, "train", policy=ev.load_teacher(str(tmp_path / "t.pt"), "cpu"))
    assert (cfg.physics_dt, cfg.substeps) == (0.0025, 8) != today
    # and --env-set is checked on that config: collision every 2nd substep, refused at today's 3.33 ms step, is
    # allowed at its 2.5 ms (the env build is reached, here replaced by a marker)
    import env as env_module

    class EnvBuilt(Exception):
        pass

    def env_built(*args, **kwargs):
        raise EnvBuilt
    monkeypatch.setattr(env_module, "CatchEnv", env_built)
    with pytest.raises(EnvBuilt):
        ev.main(["--env-set", "collide_every=2", "--device", "cpu", "--bench-tosses", "none",
                 "--checkpoint", str(tmp_path / "t.pt")])
    monkeypatch.undo()
    committed = ev.load_teacher(str(Path(__file__).resolve().parents[1] / "checkpoints/teacher.pt"), "cpu")
    saved = committed.env_overrides()
    cfg = ev.make_env_cfg(args, "train", policy=committed)
    assert (cfg.physics_dt, cfg.substeps) == (saved["physics_dt"], saved["substeps"])  # the committed one: its own
    # and the object's contacts as it learned them: update 3046 learned its last 87 updates under the corrected ones
    assert (cfg.object_friction_rule, cfg.object_solref) == (saved["object_friction_rule"], saved["object_solref"]) \
        == ("object", "authored")
    assert (CatchEnvCfg.object_friction_rule, CatchEnvCfg.object_solref) == ("object", "authored")
    # a teacher saved before those fields existed learned under the old rule (CatchEnvCfg.PREDATED) and is scored so
    save_checkpoint(tmp_path / "t.pt", {"format": CHECKPOINT_FORMAT, "agent": agent.state_dict(), "model": agent.describe(),
                                        "config": {"env": {"seed": 0}}})
    cfg = ev.make_env_cfg(args, "train", policy=ev.load_teacher(str(tmp_path / "t.pt"), "cpu"))
    assert (cfg.object_friction_rule, cfg.object_solref) == ("max", "variant_default")
    assert ev.make_env_cfg(args, "train", policy=ev.StillPolicy()).overhand_pose == "palm_forward"  # the default


def test_committed_student_is_scored_with_the_detection_it_was_trained_at():
    """The committed student learned on detections from a render three times finer than its 64x64 image
    (detect_supersample 3): evaluate.py scores it so by default, and --detect-supersample overrides that. No scene."""
    root = os.path.join(os.path.dirname(__file__), "..")
    policy = ev.load_student(os.path.join(root, "checkpoints/student.pt"), "cpu")
    trained = ev.make_env_cfg(ev.EvalArgs(policy="student"), "train", policy=policy)
    assert trained.detect_supersample == 3 and (trained.depth_width, trained.depth_height) == (64, 64)
    assert trained.proprio_object == "detect_vel"
    plain = ev.make_env_cfg(ev.EvalArgs(policy="student", detect_supersample=1), "train", policy=policy)
    assert plain.detect_supersample == 1 and dataclasses.replace(plain, detect_supersample=3) == trained


def test_student_checkpoint_loads_and_asks_for_its_depth_camera(env, tmp_path):
    from models import StudentNetCfg, StudentPolicy
    from train_student import CHECKPOINT_FORMAT as STUDENT_FORMAT

    dims = {"depth": (1, 24, 32), "proprio": env.obs_dims["proprio"]}
    student = StudentPolicy(dims, env.num_actions, StudentNetCfg(cnn_channels=(4, 8), cnn_features=16, rnn_hidden=16,
                                                                 mlp_hidden=(16,)))
    save_checkpoint(tmp_path / "student.pt", {"format": STUDENT_FORMAT, "student": student.state_dict(),
                                              "model": student.describe()})
    policy = ev.load_student(str(tmp_path / "student.pt"), "cpu")
    assert policy.env_overrides()["depth"] is True
    assert (policy.env_overrides()["depth_height"], policy.env_overrides()["depth_width"]) == (24, 32)
    import scene  # a student that saved no env settings predates the level camera: it is shown the view it learned
    assert policy.env_overrides()["depth_camera_target"] == scene.CAMERA_TARGET_FIRST
    save_checkpoint(tmp_path / "level.pt", {"format": STUDENT_FORMAT, "student": student.state_dict(),
                                            "model": student.describe(),
                                            "env_cfg": {"depth_camera_target": list(scene.CAMERA_TARGET)}})
    assert ev.load_student(str(tmp_path / "level.pt"), "cpu").env_overrides()["depth_camera_target"] == scene.CAMERA_TARGET
    with pytest.raises(CheckpointError, match="depth"):
        policy.check_env(env)  # the module env renders no depth
    obs = {"depth": torch.rand(env.num_envs, 1, 24, 32) * 3, "proprio": torch.randn(env.num_envs, dims["proprio"])}
    starts = torch.ones(env.num_envs, dtype=torch.bool)
    a = policy(obs, env, starts)
    assert a.shape == (env.num_envs, env.num_actions) and torch.equal(a, policy(obs, env, starts))
    tiny_checkpoint(env, tmp_path / "teacher.pt")
    with pytest.raises(CheckpointError, match="expected 'catch-student-v1'"):
        ev.load_student(str(tmp_path / "teacher.pt"), "cpu")


def test_video_of_two_worlds(env, tmp_path):
    # two episodes: every world of the env ends at least twice, more records than the tracker starts with (a GPU run
    # with 512 worlds overflowed it, a CUDA index assert)
    path = ev.record_video(open_hand(env), env, str(tmp_path / "clip.mp4"), worlds=2, episodes=2, size=(64, 48))
    assert os.path.getsize(path) > 1000
    from PIL import Image

    with Image.open(path) as im:
        assert im.size == (64, 48)
        frames = getattr(im, "n_frames", 1)
        assert frames >= 5
        im.seek(frames // 2)
        pixels = np.asarray(im.convert("RGB"), dtype=float)
    assert pixels.std() > 10  # a picture, not a blank frame


def test_cli_is_deterministic_given_the_seed(manifest, ev_env, tmp_path):
    """Two runs at one seed give the same report; the report names the update its checkpoint was saved at."""
    ckpt = tmp_path / "tiny.pt"
    tiny_checkpoint(ev_env, ckpt)
    payload = torch.load(ckpt, map_location="cpu", weights_only=False)
    save_checkpoint(ckpt, {**payload, "update": 7})
    out = []
    for run in ("a", "b"):
        argv = ["--checkpoint", str(ckpt), "--manifest", manifest, "--num-envs", "2", "--episodes-per-object", "1",
                "--bench-tosses", "none", "--device", "cpu", "--seed", "5", "--out", str(tmp_path / run), "--test"]
        assert ev.main(argv) == 0
        out.append(json.loads((tmp_path / run / "results.json").read_text()))
    a, b = out
    for r in (a, b):
        r["meta"].pop("date"), r["meta"].pop("wall_s"), r["meta"].pop("command")
    assert a == b
    assert a["meta"]["num_envs"] == 2 and a["meta"]["device_name"].startswith("CPU")
    assert a["episodes"] >= 2 and a["success_rate"] is not None
    assert a["meta"]["checkpoint_update"] == 7 and "(teacher, update 7)" in (tmp_path / "a" / "results.md").read_text()


def evaluate_tiny(ev_env, manifest, tmp_path, capsys, flag: str, bad: str, good: str) -> dict:
    """A tiny checkpoint evaluated with `flag`: the out-of-range value `bad` is refused with a clear error, then 2
    worlds x 2 episodes per object run at `good`; returns results.json (results.md beside it in tmp_path / "ev")."""
    ckpt = tmp_path / "tiny.pt"
    tiny_checkpoint(ev_env, ckpt)
    base = ["--checkpoint", str(ckpt), "--manifest", manifest, "--bench-tosses", "none", "--device", "cpu"]
    assert ev.main(base + [flag, bad]) == 2
    assert f"{flag} must be in [0, 1]" in capsys.readouterr().err
    assert ev.main(base + ["--num-envs", "2", "--episodes-per-object", "2", flag, good,
                           "--out", str(tmp_path / "ev")]) == 0
    return json.loads((tmp_path / "ev" / "results.json").read_text())


def test_throw_stage_evaluates_a_curriculum_stage_and_reports_reach(manifest, ev_env, tmp_path, capsys):
    res = evaluate_tiny(ev_env, manifest, tmp_path, capsys, "--throw-stage", "1.5", "0")
    assert res["meta"]["throw_stage"] == 0.0
    assert "Throws of curriculum stage 0" in (tmp_path / "ev" / "results.md").read_text()
    # the first stage's targets lie within ~15 cm of either start pose's palm centre: no episode in the far bins
    assert sum(e["episodes"] for e in res["per_reach"].values()) == res["episodes"] >= 4
    assert res["per_reach"]["0.2-0.3"]["episodes"] == res["per_reach"]["0.3-0.4"]["episodes"] == 0
    assert res["per_reach"][">0.4"]["episodes"] == 0
    assert sum(e["episodes"] for e in res["per_flight"].values()) == res["episodes"]


def test_overhand_share_evaluates_one_mode(manifest, ev_env, tmp_path, capsys):
    res = evaluate_tiny(ev_env, manifest, tmp_path, capsys, "--overhand-share", "-0.1", "1")
    assert res["meta"]["overhand_share"] == 1.0
    assert res["per_mode"]["overhand"]["episodes"] == res["episodes"] >= 4
    assert res["per_mode"]["underhand"]["episodes"] == 0
    assert "Overhand share 1" in (tmp_path / "ev" / "results.md").read_text()


def test_video_only_films_the_replayed_tosses(manifest, ev_env, tmp_path, capsys):
    from env import BENCHMARK_TOSSES

    ckpt = tmp_path / "tiny.pt"
    tiny_checkpoint(ev_env, ckpt)
    with open(BENCHMARK_TOSSES) as f:
        bench = json.load(f)["tosses"]
    toss_file = tmp_path / "tosses.json"
    toss_file.write_text(json.dumps({"tosses": [dict(bench[i], object=name) for i, name in ((0, "my_ball"), (3, "my_box"))]}))
    clip = tmp_path / "clip.gif"
    argv = ["--checkpoint", str(ckpt), "--manifest", manifest, "--bench-tosses", str(toss_file), "--device", "cpu",
            "--video-only", "--video-worlds", "2", "--video-episodes", "1", "--video-size", "64", "48"]
    assert ev.main(argv) == 2  # no --video: nothing to film into
    assert "--video FILE" in capsys.readouterr().err
    assert ev.main(argv + ["--video", str(clip), "--out", str(tmp_path / "res")]) == 0
    from PIL import Image

    with Image.open(clip) as im:
        assert im.size == (64, 48) and getattr(im, "n_frames", 1) >= 5
    assert not (tmp_path / "res").exists()  # nothing was evaluated


def test_still_baseline_needs_no_checkpoint_and_holds_the_start_pose(manifest, ev_env, tmp_path):
    """--policy still: the zero-action baseline runs with no checkpoint, and zero actions keep the arm where it started."""
    argv = ["--policy", "still", "--checkpoint", str(tmp_path / "missing.pt"), "--manifest", manifest, "--num-envs", "2",
            "--episodes-per-object", "1", "--bench-tosses", "none", "--device", "cpu", "--out", str(tmp_path / "still")]
    assert ev.main(argv) == 0
    res = json.loads((tmp_path / "still" / "results.json").read_text())
    assert res["meta"]["policy"] == "still" and "still" in res["meta"]["checkpoint"] and res["episodes"] >= 2

    policy, obs = ev.StillPolicy(), ev_env.reset()
    starts = torch.ones(ev_env.num_envs, dtype=torch.bool)
    arm_start = ev_env.q[:, :6].clone()
    ended = torch.zeros(ev_env.num_envs, dtype=torch.bool)
    for _ in range(15):
        obs, _, done, _ = ev_env.step(policy(obs, ev_env, starts))
        ended |= done
        starts = done
    assert (~ended).any()
    drift = (ev_env.q[:, :6] - arm_start).abs().amax(dim=1)[~ended]
    assert (drift < 0.02).all(), drift


def test_action_noise_acts_around_the_policy_reproducibly(capsys):
    # --action-noise: the policy as its training drives the worlds (a DAgger student acts with noise); the noise has
    # the sigma asked for, stays inside the env's clamp, and repeats with the seed
    env = type("Env", (), {"num_envs": 64, "num_actions": 22})()
    starts = torch.zeros(env.num_envs, dtype=torch.bool)

    def actions(seed: int) -> torch.Tensor:
        noisy = ev.NoisyPolicy(ev.StillPolicy(), 0.2, seed)
        assert noisy.path == ev.StillPolicy.path  # the wrapped policy's attributes
        return torch.stack([noisy({}, env, starts) for _ in range(3)])

    a = actions(0)
    assert abs(float(a.square().mean().sqrt()) - 0.2) < 0.01 and float(a.abs().max()) <= 1.0
    assert torch.equal(a, actions(0)) and not torch.equal(a, actions(1))
    assert not torch.equal(a[0], a[1])  # fresh noise every step
    assert ev.main(["--policy", "still", "--action-noise", "-0.1", "--device", "cpu"]) == 2
    assert "--action-noise must be >= 0" in capsys.readouterr().err
    # the supersampled detection is a student's, and odd (an even factor would shift its image a quarter pixel)
    for policy, factor in (("still", "3"), ("student", "2"), ("student", "0")):
        assert ev.main(["--policy", policy, "--detect-supersample", factor, "--device", "cpu"]) == 2
        assert "--detect-supersample must be odd" in capsys.readouterr().err

    class PastTheBound:  # a teacher or student whose means lie past the env's clamp, as many of theirs do
        path = "(past the bound)"

        def mean(self, obs, env, starts):
            return torch.full((env.num_envs, env.num_actions), 2.5)

        def __call__(self, obs, env, starts):
            return self.mean(obs, env, starts).clamp(-1.0, 1.0)

    # the noise goes on the unclamped mean, as in training (train_student.collect), so a mean 2.5 past the bound
    # stays on it under sigma 0.2; on the clamped one, half its actions would fall inside
    assert torch.equal(ev.NoisyPolicy(PastTheBound(), 0.2)({}, env, starts), torch.ones(64, 22))


def test_env_set_changes_only_the_fields_named_over_the_checkpoints_own(capsys):
    """--env-set (a diagnosis) sets CatchEnvCfg fields for one evaluation, over what the committed teacher's checkpoint
    asks for, and leaves the rest as the protocol's; a field that does not exist or a bad value is one clear error,
    before any env is built. No scene."""
    root = os.path.join(os.path.dirname(__file__), "..")
    teacher = ev.load_teacher(os.path.join(root, "checkpoints/teacher.pt"), "cpu")
    protocol = ev.make_env_cfg(ev.EvalArgs(), "train", policy=teacher)
    exact = ev.make_env_cfg(ev.EvalArgs(env_set=("noise_obj_vel=0", "obs_latency_steps=[1, 1]", "substeps=8")),
                            "train", policy=teacher)
    assert (exact.noise_obj_vel, exact.obs_latency_steps, exact.substeps) == (0, (1, 1), 8)
    assert protocol.noise_obj_vel > 0 and protocol.substeps == teacher.env_overrides()["substeps"] != 8
    assert dataclasses.replace(exact, noise_obj_vel=protocol.noise_obj_vel, obs_latency_steps=protocol.obs_latency_steps,
                               substeps=protocol.substeps) == protocol
    for bad, says in (("noise_obj_speed=0", "a CatchEnvCfg field"), ("noise_obj_vel", "a CatchEnvCfg field"),
                      ("noise_obj_vel=fast", "must be JSON"), ("obs_latency_steps=[9,2]", "low <= high")):
        assert ev.main(["--env-set", bad, "--device", "cpu", "--policy", "still"]) == 2
        assert says in capsys.readouterr().err, bad
    # the fields are checked together with the checkpoint's own: collision every 2nd substep needs the shorter step
    assert ev.main(["--env-set", "collide_every=2", "--device", "cpu", "--checkpoint", teacher.path]) == 2
    assert "speculative-contact gap" in capsys.readouterr().err


def test_paired_tosses_give_two_policies_the_same_throws_in_launch_order(manifest, ev_env, tmp_path, capsys):
    """--paired-tosses: the still robot and the scripted catcher, whose episodes end at different times and so free
    their worlds in a different order, meet the same n-th throw (object and speed, by launch index) at one seed, and
    the report lists each throw's outcome by its index; with --throw-stage it is refused."""
    base = ["--manifest", manifest, "--bench-tosses", "none", "--device", "cpu", "--num-envs", "4",
            "--episodes-per-object", "4", "--seed", "2", "--paired-tosses"]
    throws = {}
    for policy in ("still", "scripted"):
        assert ev.main(base + ["--policy", policy, "--out", str(tmp_path / policy)]) == 0
        res = json.loads((tmp_path / policy / "results.json").read_text())
        throws[policy] = res["throws"]
        assert res["meta"]["toss_table"] > 0 and len(res["throws"]["index"]) == res["episodes"] == 8
    still, scripted = throws["still"], throws["scripted"]
    assert still["index"] == scripted["index"] == list(range(8))  # the first 8 launched are the counted ones
    assert still["object"] == scripted["object"] and still["speed"] == scripted["speed"]
    assert len(set(still["speed"])) == 8  # drawn, not one throw repeated
    # each throw's randomised physics comes with it, the same for both policies, drawn within the configured ranges
    from env import CatchEnvCfg
    cfg = CatchEnvCfg()
    for key, (lo, hi) in (("friction", cfg.object_friction_range), ("mass_scale", cfg.object_mass_range),
                          ("obs_latency", cfg.obs_latency_steps), ("pd_gains", cfg.pd_gain_range)):
        assert still[key] == scripted[key] and len(still[key]) == 8, key
        assert all(lo - 1e-4 <= v <= hi + 1e-4 for v in still[key]), (key, still[key])
    assert len(set(still["friction"])) == 8 and set(still["mode"]) <= {0.0, 1.0}
    for listed in (still, scripted):  # and its outcome: "success" exactly where it was caught
        assert [o == "success" for o in listed["outcome"]] == listed["success"]
        assert set(listed["outcome"]) <= {"success", *ev.FAILURE_CLASSES}
    # and what it asked of the arm: the flight time (the throw's alone) and the palm's distance to the target at launch
    # (the policy's: both start from the start pose, but a policy may move the palm while it waits for the launch),
    # binned as the report's own tables bin them
    assert still["flight"] == scripted["flight"] and np.allclose(still["reach"], scripted["reach"], atol=0.05)
    report = json.loads((tmp_path / "still" / "results.json").read_text())
    for key, bins, table_key in (("flight", ev.FLIGHT_BINS, "per_flight"), ("reach", ev.REACH_BINS, "per_reach")):
        counts = np.bincount(ev.bin_index(np.asarray(still[key]), bins), minlength=len(bins))
        assert counts.tolist() == [report[table_key].get(label, {}).get("episodes", 0)
                                   for label in ev.bin_labels(bins)], key
    # docs/throws_by_physics.py: a CPU report's table drawn again from its meta is the one its throws ran with (what
    # --rebuild gives reports written before the physics was listed), and the split counts every throw once
    sys.path.insert(0, str(Path(ev.__file__).parent / "docs"))
    import throws_by_physics
    meta = json.loads((tmp_path / "still" / "results.json").read_text())["meta"]
    rebuilt = throws_by_physics.rebuilt_physics(meta, still["object"], np.asarray(still["index"]))
    for key in ev.THROW_PHYSICS:
        assert np.allclose(rebuilt[key], still[key], atol=1e-4), (key, rebuilt[key], still[key])
    table = throws_by_physics.main([str(tmp_path / "still"), str(tmp_path / "scripted")])
    assert table["throws"] == 16 and table["caught"] == sum(still["success"]) + sum(scripted["success"])
    assert sum(cell["throws"] for cell in table["friction"]) == 16 and 2 <= len(table["friction"]) <= 3
    by_object = throws_by_physics.main(["--by-object", "mode", str(tmp_path / "still")])["by_object"]["objects"]
    names = meta["objects"]  # each throw in its object's row, in its mode's column
    for o, name in enumerate(names):
        listed = [m for obj, m in zip(still["object"], still["mode"]) if obj == o]
        assert [c["throws"] for c in by_object.get(name, [])] == ([listed.count(0.0), listed.count(1.0)]
                                                                if listed else []), name
    # --by flight reach and --outcomes flight count every throw once, in its own flight bin
    crossed = throws_by_physics.main(["--by", "flight", "reach", "--outcomes", "flight", str(tmp_path / "still"),
                                      str(tmp_path / "scripted")])
    assert sum(c["throws"] for row in crossed["by"]["cells"].values() for c in row) == 16
    flight_bins = np.bincount(ev.bin_index(np.asarray(still["flight"] + scripted["flight"]), ev.FLIGHT_BINS), minlength=4)
    outcomes = crossed["outcomes"]["bins"]
    assert [outcomes.get(label, {}).get("throws", 0) for label in ev.bin_labels(ev.FLIGHT_BINS)] == flight_bins.tolist()
    assert sum(v for bin_ in outcomes.values() for k, v in bin_.items() if k != "throws") == 16
    assert sum(bin_.get("success", 0) for bin_ in outcomes.values()) == crossed["caught"]
    assert "Throws drawn up front in launch order" in (tmp_path / "still" / "results.md").read_text()
    capsys.readouterr()
    assert ev.main(base + ["--policy", "still", "--throw-stage", "0.5"]) == 2
    assert "--paired-tosses draws the throws once" in capsys.readouterr().err


def test_the_speed_plot_finds_the_other_split_in_a_gzipped_sibling_report(tmp_path):
    """A fresh training-object report beside a committed novel-object one, gzipped by docs/shrink_tree.py: the
    success-by-speed plot still finds the novel split to draw beside it; a broken .gz next to it is passed over."""
    import gzip
    novel = {"meta": {"split": "novel"}, "per_speed": {"0-3": {"rate": 0.7, "n": 10}}}
    (tmp_path / "committed_novel").mkdir()
    with gzip.open(tmp_path / "committed_novel" / "results.json.gz", "wt") as f:
        json.dump(novel, f)
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "results.json.gz").write_bytes(b"not gzip")
    (tmp_path / "mine_train").mkdir()
    assert ev._other_split_results(str(tmp_path / "mine_train"), "train") == novel
    assert ev._other_split_results(str(tmp_path / "mine_train"), "novel") is None  # the same split is not "other"
