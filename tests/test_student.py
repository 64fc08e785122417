"""The depth student: DAgger labels come from the teacher, a distillation update learns, ONNX export matches."""

import dataclasses
import os

import numpy as np
import pytest
import torch

import train_student as ts
from models import ActorCritic, CheckpointError, StudentNetCfg, StudentPolicy, save_checkpoint
from test_env import write_user_manifest

DEPTH = (1, 16, 16)
PROPRIO = 74
ACTIONS = 22


def small_cfg(**kw):
    return ts.resolve(ts.StudentCfg(device="cpu", num_envs=2, num_minibatches=1, horizon=4, seq_len=2,
                                    depth_width=DEPTH[2], depth_height=DEPTH[1], **kw))


def test_one_distillation_update_lowers_the_imitation_loss():
    torch.manual_seed(0)
    cfg = small_cfg(epochs=1, action_noise=False)
    student = StudentPolicy({"depth": DEPTH, "proprio": PROPRIO}, ACTIONS, StudentNetCfg(rnn_hidden=32, mlp_hidden=(32,)))
    T, N = cfg.horizon, cfg.num_envs
    buf = {"depth": (torch.rand(T, N, *DEPTH) * 3).half(), "proprio": torch.randn(T, N, PROPRIO),
           "starts": torch.zeros(T, N, dtype=torch.bool), "label": torch.rand(T, N, ACTIONS) * 2 - 1,
           "aux_target": torch.randn(T, N, 3) * 0.1,
           "h0": torch.zeros(T // cfg.seq_len, 1, N, 32)}
    teacher_std = torch.full((ACTIONS,), 0.5)
    optimizer = torch.optim.Adam(student.parameters(), lr=3e-3)

    def imitation():
        with torch.no_grad():
            mean, _ = student.sequence({"depth": buf["depth"].float(), "proprio": buf["proprio"]}, buf["h0"][0],
                                       buf["starts"])
            return float(((mean - buf["label"]).square() / teacher_std.square()).mean())

    before = imitation()
    for _ in range(5):
        ts.update(student, optimizer, buf, teacher_std, cfg, torch.Generator().manual_seed(0))
    assert imitation() < 0.8 * before


class ConstantTeacher(torch.nn.Module):
    """A teacher whose action is always the same: whatever the labels are, they must be this."""

    def __init__(self, value):
        super().__init__()
        self.value = value

    def initial_hidden(self, n, device=None):
        return {"actor": torch.zeros(1, n, 4), "critic": torch.zeros(1, n, 4)}

    def act_deterministic(self, obs, hidden):
        return torch.full((obs["policy"].shape[0], ACTIONS), self.value), hidden


@pytest.fixture(scope="module")
def depth_env_small(tmp_path_factory):
    from env import CatchEnv, CatchEnvCfg

    manifest = write_user_manifest(tmp_path_factory.mktemp("student_objects"))
    env = CatchEnv(2, "cpu", CatchEnvCfg(manifest=manifest, object_scales=(1.0,), depth=True,
                                         depth_width=DEPTH[2], depth_height=DEPTH[1], seed=5))
    env.reset()
    return env


def test_dagger_labels_come_from_the_teacher_and_the_student_drives(depth_env_small):
    env = depth_env_small
    cfg = small_cfg(action_noise=False)
    student = StudentPolicy(env.obs_dims, env.num_actions, StudentNetCfg(rnn_hidden=32, mlp_hidden=(32,)))
    with torch.no_grad():  # a student that pushes every joint the other way from the teacher
        student.action_mean.bias.fill_(-0.5)
    teacher = ConstantTeacher(0.3)
    T, N = cfg.horizon, cfg.num_envs
    buf = {"depth": torch.zeros(T, N, *env.obs_dims["depth"], dtype=torch.float16),
           "proprio": torch.zeros(T, N, env.obs_dims["proprio"]), "starts": torch.zeros(T, N, dtype=torch.bool),
           "label": torch.zeros(T, N, env.num_actions), "aux_target": torch.zeros(T, N, 3),
           "h0": torch.zeros(T // cfg.seq_len, 1, N, 32)}
    obs = env.reset()
    cursor = {"obs": obs, "h_student": student.initial_hidden(N), "h_teacher": teacher.initial_hidden(N),
              "starts": torch.ones(N, dtype=torch.bool)}
    ts.collect(env, student, teacher, buf, cursor, cfg)
    assert torch.equal(buf["label"], torch.full_like(buf["label"], 0.3))
    # the env was stepped with the student's action (the env keeps the last action it was given)
    with torch.no_grad():
        mean, _, _ = student.step(cursor["obs"], student.initial_hidden(N))
    assert torch.allclose(env.prev_action, torch.full_like(env.prev_action, -0.5), atol=0.05)
    assert not torch.allclose(env.prev_action, torch.full_like(env.prev_action, 0.3), atol=0.1)
    # the student's inputs are depth images and proprioception only
    assert buf["depth"].float().max() <= env.cfg.depth_far and buf["depth"].float().min() >= env.cfg.depth_near - 0.05


def test_onnx_export_matches_pytorch(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(1)
    student = StudentPolicy({"depth": DEPTH, "proprio": PROPRIO}, ACTIONS, StudentNetCfg(rnn_hidden=32, mlp_hidden=(32,)))
    student.proprio_normalizer.update(torch.randn(100, PROPRIO) * 2 + 1)
    student_path = str(tmp_path / "student.pt")
    save_checkpoint(student_path, {"format": ts.CHECKPOINT_FORMAT, "student": student.state_dict(),
                                   "model": student.describe()})
    teacher = ActorCritic({"policy": 107, "critic": 107, "proprio": PROPRIO}, ACTIONS)
    teacher.update_obs_normalizers({"policy": torch.randn(50, 107), "critic": torch.randn(50, 107)})
    teacher_path = str(tmp_path / "teacher.pt")
    save_checkpoint(teacher_path, {"format": "catch-teacher-v1", "agent": teacher.state_dict(),
                                   "model": teacher.describe(), "env": {}})
    written = ts.export_onnx(student_path, teacher_path, str(tmp_path / "policy.onnx"))
    assert [os.path.basename(p) for p in written] == ["policy.onnx", "policy_teacher.onnx"]

    depth = torch.rand(3, *DEPTH) * 3
    proprio = torch.randn(3, PROPRIO)
    hidden = torch.randn(1, 3, 32)
    with torch.no_grad():
        ref_a, _, ref_h = student.step({"depth": depth, "proprio": proprio}, hidden)
    out_a, out_h = ort.InferenceSession(written[0]).run(None, {"depth": depth.numpy(), "proprio": proprio.numpy(),
                                                               "hidden": hidden.numpy()})
    np.testing.assert_allclose(out_a, ref_a.clamp(-1, 1).numpy(), atol=1e-5)
    np.testing.assert_allclose(out_h, ref_h.numpy(), atol=1e-5)

    obs = torch.randn(3, 107)
    th = torch.randn(1, 3, teacher.cfg.rnn_hidden)
    ref_a, ref_h = teacher.act_deterministic({"policy": obs}, {"actor": th, "critic": th[:0]})
    out_a, out_h = ort.InferenceSession(written[1]).run(None, {"policy": obs.numpy(), "hidden": th.numpy()})
    np.testing.assert_allclose(out_a, ref_a.clamp(-1, 1).numpy(), atol=1e-5)
    np.testing.assert_allclose(out_h, ref_h["actor"].numpy(), atol=1e-5)


def test_a_missing_teacher_gives_one_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="nope.pt"):
        ts.load_teacher(str(tmp_path / "nope.pt"), "cpu")
