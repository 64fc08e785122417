"""The depth student: DAgger labels come from the teacher, a distillation update learns, ONNX export matches; the
optional PPO term (issue 5) leaves pure DAgger untouched, joins the gradient once started, and resumes exactly."""

import copy
import csv
import dataclasses
import math
import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import train_student as ts
from models import (ActorCritic, ActorCriticCfg, CheckpointError, DepthProprioEncoder, StudentNetCfg, StudentPolicy, gaussian_log_prob, load_checkpoint,
                    save_checkpoint)
from test_env import write_user_manifest

DEPTH = (1, 16, 16)
PROPRIO = 74
ACTIONS = 22


def small_cfg(**kw):
    base = dict(device="cpu", num_envs=2, num_minibatches=1, horizon=4, seq_len=2, depth_width=DEPTH[2],
                depth_height=DEPTH[1])
    return ts.fill_from_teacher(ts.resolve(ts.StudentCfg(**{**base, **kw})), None)  # gamma, reward_scale: defaults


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


@pytest.mark.parametrize("encoder", ["conv", "spatial_softmax"])
def test_the_depth_encoder_can_learn_where_an_object_is_in_the_image(encoder):
    """A one-pixel object at 1 m (a throw beyond ~1 m at the student's 64x64) anywhere on a 3 m background: the
    encoder's features, through one linear layer, learn its pixel position to 15% of the spread of positions within
    400 Adam steps (the aux head's job, on a toy image), scored on 512 fresh images every 50 steps (measured: the
    spatial softmax is there by step 150, the strided conv by 300-350). Reading depth instead of nearness, neither
    encoder learnt it."""
    torch.manual_seed(0)
    shape, batch = (1, 64, 64), 64
    encoder_net = DepthProprioEncoder(shape, 4, StudentNetCfg(encoder=encoder))
    head = torch.nn.Linear(encoder_net.out_dim, 2)
    optimizer = torch.optim.Adam([*encoder_net.parameters(), *head.parameters()], lr=3e-3)
    held_out = torch.Generator().manual_seed(1)  # its own stream: the training images are those of a plain 400 steps

    def images(n, generator=None):
        pixel = torch.randint(0, shape[1], (n, 2), generator=generator)
        depth = torch.full((n, *shape), 3.0)
        depth[torch.arange(n), 0, pixel[:, 0], pixel[:, 1]] = 1.0
        return {"depth": depth, "proprio": torch.zeros(n, 4)}, pixel.float() / (shape[1] - 1) * 2 - 1

    relative_rms = []
    for step in range(1, 401):
        obs, where = images(batch)
        loss = (head(encoder_net(obs)) - where).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 50 == 0:  # stop once learnt: the spatial softmax takes a third of the steps (a minute on 2 cores)
            obs, where = images(512, held_out)
            with torch.no_grad():
                relative_rms.append(((head(encoder_net(obs)) - where).square().mean().sqrt() / where.std()).item())
            if relative_rms[-1] < 0.15:
                break
    assert relative_rms[-1] < 0.15, f"rms / spread every 50 steps: {[round(r, 3) for r in relative_rms]}"


def test_the_near_weighted_aux_loss_counts_a_miss_at_the_palm_more_than_one_far_away():
    """StudentCfg.aux_near_scale: the same 5 cm error costs more 0.1 m from the palm than 2 m from it (by
    (2 + s) / (0.1 + s)); at 0 the loss is the plain mean squared error, as distill_loss always computed it."""
    target = torch.tensor([[0.1, 0.0, 0.0], [2.0, 0.0, 0.0]])
    miss_near = target + torch.tensor([[0.05, 0.0, 0.0], [0.0, 0.0, 0.0]])
    miss_far = target + torch.tensor([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]])
    for est in (miss_near, miss_far):
        assert torch.isclose(ts.aux_square_error(est, target), (est - target).square().mean())
    near, far = ts.aux_square_error(miss_near, target, 0.3), ts.aux_square_error(miss_far, target, 0.3)
    assert torch.isclose(near / far, torch.tensor(2.3 / 0.4))
    # normalised: an error of one size everywhere costs what the plain loss says
    assert torch.isclose(ts.aux_square_error(target + 0.05, target, 0.3), ts.aux_square_error(target + 0.05, target))
    with pytest.raises(ValueError, match="aux_near_scale"):
        small_cfg(aux_near_scale=-0.1)


def test_a_student_saved_before_nearness_still_reads_depth(tmp_path):
    """Students saved before nearness became the default (their net config has no depth_input; the committed one up to
    the thirty-fourth session was one) were trained on depth (empty = 1): such a checkpoint must load reading depth, and
    act on a depth image as a net built to read depth does, or it would see every image inverted."""
    from evaluate import load_student
    from train_student import CHECKPOINT_FORMAT

    old = StudentPolicy({"depth": DEPTH, "proprio": PROPRIO}, ACTIONS,
                        StudentNetCfg(cnn_channels=(4, 8), cnn_features=16, rnn_hidden=16, mlp_hidden=(16,)))
    described = old.describe()
    described["cfg"] = {k: v for k, v in described["cfg"].items() if k != "depth_input"}  # as saved before the field
    save_checkpoint(tmp_path / "old.pt", {"format": CHECKPOINT_FORMAT, "student": old.state_dict(), "model": described})
    committed = load_student(str(tmp_path / "old.pt"), "cpu").student
    assert committed.cfg.depth_input == "depth" and StudentNetCfg().depth_input == "nearness"
    as_nearness = StudentPolicy(committed.obs_dims, committed.num_actions,
                                dataclasses.replace(committed.cfg, depth_input="nearness"))
    as_nearness.load_state_dict(committed.state_dict())
    obs = {"depth": torch.rand(2, *committed.obs_dims["depth"]) * 3,
           "proprio": torch.randn(2, committed.obs_dims["proprio"])}
    with torch.no_grad():  # the setting is what decides how the same weights see the image
        assert not torch.allclose(committed.trunk.encoder(obs), as_nearness.trunk.encoder(obs))


class Negate(torch.nn.Module):
    def forward(self, x):
        return -x


@pytest.mark.parametrize("depth_input", ["nearness", "depth"])
@pytest.mark.parametrize("object_px", [4, 1])
def test_a_keypoint_sits_on_the_object_it_attends_to(object_px, depth_input):
    """spatial_softmax: a keypoint map that peaks where the object is gives that pixel's (x = column, y = row) in
    [-1, 1] and the image's value there (its nearness, or its depth for older students), also for a one-pixel
    object, which an averaged value would blend into the background. The maps are replaced by the pooled image."""
    cfg = StudentNetCfg(encoder="spatial_softmax", keypoints=1, depth_input=depth_input)
    encoder_net = DepthProprioEncoder((1, 64, 64), 4, cfg)
    # maps at 1/4 of the image, highest where the object is
    encoder_net.cnn = torch.nn.MaxPool2d(4) if depth_input == "nearness" else torch.nn.Sequential(Negate(),
                                                                                                  torch.nn.MaxPool2d(4))
    with torch.no_grad():
        encoder_net.log_temperature.fill_(math.log(50.0))  # sharpened, so the near pixel wins
    empty, at_object = (0.0, 0.8) if depth_input == "nearness" else (1.0, 0.2)
    image = torch.full((1, 1, 64, 64), empty)
    image[0, 0, 40:40 + object_px, 8:8 + object_px] = at_object  # rows 40-43 -> map row 10 of 16; columns 8-11 -> 2
    x, y, value_there, right_m, up_m, ahead_m = encoder_net.keypoints(image)[0, 0].tolist()
    assert x == pytest.approx(2 / 15 * 2 - 1, abs=0.01) and y == pytest.approx(10 / 15 * 2 - 1, abs=0.01)
    assert value_there == pytest.approx(at_object, abs=0.01)
    # the cell's centre (pixel 10, 42 of 64) back-projected at the object's depth through the 100 deg camera
    object_m = 0.1 + 2.9 * 0.2
    tan_up = math.tan(math.radians(cfg.depth_fov_deg) / 2)
    assert ahead_m == pytest.approx(object_m, abs=0.01)
    assert right_m == pytest.approx((10 - 32) / 32 * tan_up * object_m, abs=0.005)
    assert up_m == pytest.approx(-(42 - 32) / 32 * tan_up * object_m, abs=0.005)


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


def dagger_buffer_and_cursor(env, cfg, student, teacher):
    """An empty DAgger rollout buffer for a 32-unit GRU student, and the cursor collect() starts from: the env reset."""
    T, N = cfg.horizon, cfg.num_envs
    buf = {"depth": torch.zeros(T, N, *env.obs_dims["depth"], dtype=torch.float16),
           "proprio": torch.zeros(T, N, env.obs_dims["proprio"]), "starts": torch.zeros(T, N, dtype=torch.bool),
           "label": torch.zeros(T, N, env.num_actions), "aux_target": torch.zeros(T, N, 3),
           "h0": torch.zeros(T // cfg.seq_len, 1, N, 32)}
    cursor = {"obs": env.reset(), "h_student": student.initial_hidden(N), "h_teacher": teacher.initial_hidden(N),
              "starts": torch.ones(N, dtype=torch.bool)}
    return buf, cursor


def test_dagger_labels_come_from_the_teacher_and_the_student_drives(depth_env_small):
    env = depth_env_small
    cfg = small_cfg(action_noise=False)
    student = StudentPolicy(env.obs_dims, env.num_actions, StudentNetCfg(rnn_hidden=32, mlp_hidden=(32,)))
    with torch.no_grad():  # a student that pushes every joint the other way from the teacher
        student.action_mean.bias.fill_(-0.5)
    teacher = ConstantTeacher(0.3)
    N = cfg.num_envs
    buf, cursor = dagger_buffer_and_cursor(env, cfg, student, teacher)
    ts.collect(env, student, teacher, buf, cursor, cfg)
    assert torch.equal(buf["label"], torch.full_like(buf["label"], 0.3))
    # the env was stepped with the student's action (the env keeps the last action it was given)
    with torch.no_grad():
        mean, _, _ = student.step(cursor["obs"], student.initial_hidden(N))
    assert torch.allclose(env.prev_action, torch.full_like(env.prev_action, -0.5), atol=0.05)
    assert not torch.allclose(env.prev_action, torch.full_like(env.prev_action, 0.3), atol=0.1)
    # the student's inputs are depth images and proprioception only
    assert buf["depth"].float().max() <= env.cfg.depth_far and buf["depth"].float().min() >= env.cfg.depth_near - 0.05


def test_a_teacher_driven_episode_steps_with_the_teachers_action_until_it_ends(depth_env_small):
    """StudentCfg.teacher_drive_prob (DAgger's beta): a world drawn for the teacher at its episode's start is stepped
    with the teacher's action, labelled as always, and keeps that driver until the episode ends, whatever the
    probability later falls to; its episodes are not counted in the student's success rate."""
    env = depth_env_small
    cfg = small_cfg(action_noise=False, teacher_drive_prob=1.0, teacher_drive_updates=10)
    student = StudentPolicy(env.obs_dims, env.num_actions, StudentNetCfg(rnn_hidden=32, mlp_hidden=(32,)))
    with torch.no_grad():  # the student would push every joint the other way from the teacher
        student.action_mean.weight.zero_()
        student.action_mean.bias.fill_(-0.5)
    teacher = ConstantTeacher(0.3)
    buf, cursor = dagger_buffer_and_cursor(env, cfg, student, teacher)
    cursor, roll = ts.collect(env, student, teacher, buf, cursor, cfg, drive_prob=1.0)
    assert cursor["teacher_driven"].all()
    assert torch.allclose(env.prev_action, torch.full_like(env.prev_action, 0.3))
    assert torch.equal(buf["label"], torch.full_like(buf["label"], 0.3))
    assert float(roll["teacher_driven_steps"]) == cfg.horizon * cfg.num_envs and float(roll["episodes"]) == 0
    # the probability has decayed to 0: the episodes under way keep the teacher, a new one is the student's
    # (world 0 is told its episode starts now; no episode ends in these few steps)
    starts = torch.zeros(cfg.num_envs, dtype=torch.bool)
    starts[0] = True
    cursor, _ = ts.collect(env, student, teacher, buf, dict(cursor, starts=starts), cfg, drive_prob=0.0)
    assert not cursor["teacher_driven"][0] and cursor["teacher_driven"][1:].all()
    assert torch.allclose(env.prev_action[1:], torch.full_like(env.prev_action[1:], 0.3))
    assert torch.allclose(env.prev_action[0], torch.full_like(env.prev_action[0], -0.5))
    assert [ts.teacher_drive_prob(cfg, {"update": u}) for u in (0, 5, 10, 20)] == [1.0, 0.5, 0.0, 0.0]
    with pytest.raises(ValueError, match="teacher_drive_prob"):
        small_cfg(teacher_drive_prob=1.5)
    with pytest.raises(ValueError, match="pure DAgger"):
        small_cfg(teacher_drive_prob=0.5, ppo_coef=0.1)


def test_action_std_sets_the_students_exploration_noise(depth_env_small):
    # the student's log std is untrained without the PPO term (sigma 0.37 from init_log_std -1, kept by a resume):
    # action_std is how a run acts with less noise, a resumed one included
    env = depth_env_small

    def spread_around_the_mean(**kw):
        cfg = small_cfg(**kw)
        torch.manual_seed(0)
        student = StudentPolicy(env.obs_dims, env.num_actions, StudentNetCfg(rnn_hidden=32, mlp_hidden=(32,)))
        with torch.no_grad():  # a mean near -0.5 on every action, inside the clamp even with the default noise
            student.action_mean.weight.zero_()
            student.action_mean.bias.fill_(-0.5)
        teacher = ConstantTeacher(0.3)
        buf, cursor = dagger_buffer_and_cursor(env, cfg, student, teacher)
        ts.collect(env, student, teacher, buf, cursor, cfg)
        return float((env.prev_action + 0.5).square().mean().sqrt())  # the last action the env was given

    assert 0.25 < spread_around_the_mean() < 0.5  # exp(-1) = 0.37
    assert 0.03 < spread_around_the_mean(action_std=0.05) < 0.08
    with pytest.raises(ValueError, match="action_std"):
        small_cfg(action_std=0.1, ppo_coef=0.1)
    with pytest.raises(ValueError, match="action_std"):
        small_cfg(action_std=0.0)


@pytest.mark.parametrize("label_clamp", [True, False])
def test_the_student_imitates_the_teachers_action_as_the_env_applies_it(depth_env_small, label_clamp):
    # the teacher's action means are unbounded and the env clamps every action to [-1, 1]: a label past the bound
    # would charge a student already at it for a difference the robot never sees
    env = depth_env_small
    cfg = small_cfg(action_noise=False, label_clamp=label_clamp)
    student = StudentPolicy(env.obs_dims, env.num_actions, StudentNetCfg(rnn_hidden=32, mlp_hidden=(32,)))
    teacher = ConstantTeacher(2.5)
    T, N = cfg.horizon, cfg.num_envs
    buf, cursor = dagger_buffer_and_cursor(env, cfg, student, teacher)
    ts.collect(env, student, teacher, buf, cursor, cfg)
    assert torch.equal(buf["label"], torch.full_like(buf["label"], 1.0 if label_clamp else 2.5))
    # a student at the bound has nothing left to learn from a clamped label
    teacher_std = torch.full((env.num_actions,), 0.2)
    at_bound = torch.ones_like(buf["label"])
    _, imitation, _ = ts.distill_loss(at_bound, torch.zeros(T, N, 3), buf, teacher_std, cfg)
    assert (float(imitation) == 0.0) == label_clamp


def test_students_imitate_the_raw_means_unless_told_and_old_ones_keep_them():
    from models import dataclass_from_dict

    assert dataclass_from_dict(ts.StudentCfg, {}).label_clamp is False  # a saved config without the field
    assert ts.StudentCfg().label_clamp is False  # raw means by default (docs/benchmarks.md, "Clamped labels ...")


class TruthRecordingEnv:
    """The env, keeping each observation's noise-free, undelayed object minus palm (the "now" aux truth)."""

    def __init__(self, env):
        self.env, self.truth, self.latency, self.obj_pos, self.waiting = env, [], [], [], []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self):
        obs = self.env.reset()
        self._record(obs)
        return obs

    def _record(self, obs):
        self.truth.append(self.env.obs_field(obs["critic"], "obj_minus_palm"))
        self.latency.append(self.env.obs_latency.clone())
        self.obj_pos.append(self.env.obs_field(obs["critic"], "obj_pos"))
        self.waiting.append(self.env.waiting.clone())

    def step(self, actions):
        out = self.env.step(actions)
        self._record(out[0])  # the latency is resampled where an episode ended
        return out


def test_the_aux_truth_is_where_the_teacher_saw_the_object(depth_env_small):
    """By default the student's object-position loss learns the object minus the palm as the teacher observed it, as
    many steps back as the observation latency (when the depth frame beside it was taken), not where it is now."""
    env = TruthRecordingEnv(depth_env_small)
    cfg = small_cfg(horizon=24, seq_len=4, action_noise=False)
    assert cfg.aux_target == "observed"
    student = StudentPolicy(env.obs_dims, env.num_actions, TINY_STUDENT)
    buf = ts.make_buffer(cfg, env, student)
    obs = env.reset()  # every world throws now
    N = cfg.num_envs
    cursor = {"obs": obs, "h_student": student.initial_hidden(N), "h_teacher": ConstantTeacher(0.0).initial_hidden(N),
              "starts": torch.ones(N, dtype=torch.bool)}
    ts.collect(env, student, ConstantTeacher(0.0), buf, cursor, cfg)
    truth, latency = torch.stack(env.truth), torch.stack(env.latency)  # (T + 1, N, ...): each observation's
    lo, hi = env.cfg.obs_latency_steps
    assert ((latency >= lo) & (latency <= hi)).all()
    worlds, moved = torch.arange(N), []
    for t in range(hi, cfg.horizon):
        then = truth[t - latency[t], worlds]
        # where the teacher saw it, within the env's 1 cm position noise
        assert (buf["aux_target"][t] - then).norm(dim=-1).max() < 0.06, t
        moved.append((truth[t] - then).norm(dim=-1))
    assert torch.stack(moved).max() > 0.1  # so the present truth would have been a different one
    # the students saved before this choice keep the present truth they were trained on
    assert ts.dataclass_from_dict(ts.StudentCfg, {}).aux_target == "now"
    with pytest.raises(ValueError, match="aux_target"):
        small_cfg(aux_target="future")


def test_the_image_head_learns_where_each_frame_saw_the_thrown_object(depth_env_small):
    """With image_aux_coef the student gets a head on its image features, trained on the object's position when each
    depth frame was taken (robot base frame), over the frames that show a thrown object only; one update trains it."""
    env = TruthRecordingEnv(depth_env_small)
    cfg = small_cfg(horizon=24, seq_len=4, action_noise=False, image_aux_coef=1.0)
    assert cfg.net.image_aux  # the coefficient builds the head
    student = StudentPolicy(env.obs_dims, env.num_actions, dataclasses.replace(TINY_STUDENT, image_aux=True))
    buf = ts.make_buffer(cfg, env, student)
    N = cfg.num_envs
    env.reset()  # every world throws now; then the first world's episode ends, so it waits for its next throw
    env.env._begin_wait(torch.arange(N) == 0)
    obs, _, done, _ = env.step(torch.zeros(N, env.num_actions))
    cursor = {"obs": obs, "h_student": student.initial_hidden(N), "h_teacher": ConstantTeacher(0.0).initial_hidden(N),
              "starts": done.clone()}
    ts.collect(env, student, ConstantTeacher(0.0), buf, cursor, cfg)
    # the recorded observations: reset, the step above, then collect's (buf[t] is env's t + 1)
    obj_pos, latency, waiting = (torch.stack(x)[1:] for x in (env.obj_pos, env.latency, env.waiting))
    worlds, checked = torch.arange(N), 0
    for t in range(env.cfg.obs_latency_steps[1], cfg.horizon):
        taken = t - latency[t]
        # the frame shows a thrown object exactly where the object was not waiting when the frame was taken
        assert torch.equal(buf["image_aux_mask"][t], ~waiting[taken, worlds]), t
        sel = buf["image_aux_mask"][t]
        err = (buf["image_aux_target"][t] - obj_pos[taken, worlds]).norm(dim=-1)[sel]
        assert (err < 0.06).all(), t  # within the env's 1 cm position noise
        checked += int(sel.sum())
    assert checked > 0 and not buf["image_aux_mask"].all()  # some frames were taken while the first world waited
    before = {k: v.detach().clone() for k, v in student.image_aux_head.named_parameters()}
    stats = ts.update(student, torch.optim.Adam(student.parameters(), lr=1e-3), buf, torch.ones(env.num_actions), cfg,
                      torch.Generator().manual_seed(0))
    assert math.isfinite(stats["loss/image_aux"]) and stats["loss/image_aux"] > 0
    assert any(not torch.equal(before[k], v) for k, v in student.image_aux_head.named_parameters())


@pytest.mark.parametrize("hidden", [0, 16])  # linear, and with a hidden layer (StudentNetCfg.image_aux_hidden)
def test_the_image_head_reads_the_frame_alone(hidden):
    """The image head's estimate depends on the depth frame only: not on proprioception, memory or episode starts."""
    torch.manual_seed(0)
    student = StudentPolicy({"depth": DEPTH, "proprio": PROPRIO}, ACTIONS,
                            dataclasses.replace(TINY_STUDENT, image_aux=True, image_aux_hidden=hidden))
    T, B = 5, 3
    depth, proprio = torch.rand(T, B, *DEPTH) * 3, torch.randn(T, B, PROPRIO)
    starts = torch.zeros(T, B, dtype=torch.bool)
    with torch.no_grad():
        _, aux, image = student.sequence({"depth": depth, "proprio": proprio}, student.initial_hidden(B), starts,
                                         image_aux=True)
        _, aux2, image2 = student.sequence({"depth": depth, "proprio": proprio + 1.0},
                                           torch.randn(1, B, TINY_STUDENT.rnn_hidden), starts | True, image_aux=True)
        _, _, image3 = student.sequence({"depth": depth.roll(1, dims=-1), "proprio": proprio},
                                        student.initial_hidden(B), starts, image_aux=True)
    assert image.shape == (T, B, 3)
    assert torch.allclose(image, image2, atol=1e-6) and not torch.allclose(aux, aux2, atol=1e-3)
    assert not torch.allclose(image, image3, atol=1e-4)
    plain = StudentPolicy({"depth": DEPTH, "proprio": PROPRIO}, ACTIONS, TINY_STUDENT)
    with pytest.raises(ValueError, match="image head"):
        plain.sequence({"depth": depth, "proprio": proprio}, plain.initial_hidden(B), starts, image_aux=True)
    with pytest.raises(ValueError, match="image_aux_coef"):
        small_cfg(image_aux_coef=-1.0)
    with pytest.raises(ValueError, match="image_aux_hidden"):
        StudentPolicy({"depth": DEPTH, "proprio": PROPRIO}, ACTIONS,
                      dataclasses.replace(TINY_STUDENT, image_aux=True, image_aux_hidden=-8))


@pytest.mark.parametrize("encoder", ["conv", "spatial_softmax"])
def test_onnx_export_matches_pytorch(tmp_path, encoder):
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(1)
    student = StudentPolicy({"depth": DEPTH, "proprio": PROPRIO}, ACTIONS,
                            StudentNetCfg(rnn_hidden=32, mlp_hidden=(32,), encoder=encoder))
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


# ----------------------------------------------------------------------------------------------------------------------
# PPO fine-tuning on top of the imitation (issue 5)

TINY_STUDENT = StudentNetCfg(cnn_channels=(4, 8), cnn_features=16, rnn_hidden=16, mlp_hidden=(16,))
TINY_TEACHER = ActorCriticCfg(rnn_hidden=16, mlp_hidden=(16,), critic_rnn_hidden=16, critic_mlp_hidden=(16,))
CRITIC_OBS = 16  # size of the synthetic obs["critic"] where no env is involved


def tiny_teacher(obs_dims, seed=3):
    torch.manual_seed(seed)
    teacher = ActorCritic(obs_dims, ACTIONS, TINY_TEACHER)
    teacher.update_obs_normalizers({k: torch.randn(64, obs_dims[k]) * 2 + 1 for k in ("policy", "critic")})
    teacher.value_normalizer.update(torch.randn(64, 1) * 0.3 + 0.5)
    return teacher.eval().requires_grad_(False)  # as load_teacher leaves it


def synthetic_rollout(cfg, student, critic):
    """A make_buffer() rollout filled with random data, except that the stored actions are samples of the student's
    own Gaussian on these inputs and their log-probs are the student's (so the PPO ratio starts at 1)."""
    env = SimpleNamespace(obs_dims={"depth": DEPTH, "proprio": PROPRIO, "critic": CRITIC_OBS}, num_actions=ACTIONS,
                          device=torch.device("cpu"))
    buf = ts.make_buffer(cfg, env, student, critic)
    T, N = cfg.horizon, cfg.num_envs
    g = torch.Generator().manual_seed(1)
    buf.update(depth=(torch.rand(T, N, *DEPTH, generator=g) * 3).half(),
               proprio=torch.randn(T, N, PROPRIO, generator=g),
               starts=torch.rand(T, N, generator=g) < 0.2, label=torch.rand(T, N, ACTIONS, generator=g) * 2 - 1,
               aux_target=torch.randn(T, N, 3, generator=g) * 0.1,
               h0=torch.randn(*buf["h0"].shape, generator=g) * 0.1)
    if critic is None:
        return buf
    buf["critic_obs"]["critic"] = torch.randn(T, N, CRITIC_OBS, generator=g)
    buf["critic_h0"] = torch.randn(*buf["critic_h0"].shape, generator=g) * 0.1
    with torch.no_grad():
        # stored rollouts hold no start at t = 0 of a chunk (h0 is already the reset state): make the data so
        starts = buf["starts"].clone()
        starts[::cfg.seq_len] = False
        buf["starts"] = starts
        chunk = lambda x: x.reshape(-1, cfg.seq_len, N, *x.shape[2:])
        means = [student.sequence({"depth": chunk(buf["depth"])[c].float(), "proprio": chunk(buf["proprio"])[c]},
                                  buf["h0"][c], chunk(starts)[c])[0] for c in range(T // cfg.seq_len)]
        mean = torch.cat(means)  # (T, N, A)
        buf["actions"] = mean + torch.exp(student.log_std) * torch.randn(mean.shape, generator=g)
        buf["log_probs"] = gaussian_log_prob(buf["actions"], mean, student.log_std)
    buf["values"] = torch.randn(T, N, generator=g) * 0.3
    buf["rewards"] = torch.randn(T, N, generator=g) * 0.05
    buf["dones"] = torch.rand(T, N, generator=g) < 0.1
    buf["acted"] = torch.rand(T, N, generator=g) < 0.9
    buf["last_value"] = torch.randn(N, generator=g) * 0.3
    return buf


def dagger_update_before_ppo(student, optimizer, buf, teacher_std, cfg, gen):
    """train_student.update as it was before the PPO term (commit 25ead49), written out: the reference that
    ppo_coef = 0 must reproduce bit for bit."""
    T, N, L = cfg.horizon, cfg.num_envs, cfg.seq_len
    C = T // L
    chunked = lambda x: x.reshape(C, L, N, *x.shape[2:]).transpose(0, 1).reshape(L, C * N, *x.shape[2:])
    data = {k: chunked(buf[k]) for k in ("depth", "proprio", "starts", "label", "aux_target")}
    h0 = buf["h0"].permute(1, 0, 2, 3).reshape(buf["h0"].shape[1], C * N, -1)
    stats, steps = torch.zeros(3), 0
    for _ in range(cfg.epochs):
        for mb in torch.randperm(C * N, generator=gen).chunk(cfg.num_minibatches):
            batch = {k: v[:, mb] for k, v in data.items()}
            starts = batch["starts"].clone()
            starts[0] = False
            mean, aux = student.sequence({"depth": batch["depth"].float(), "proprio": batch["proprio"]}, h0[:, mb],
                                         starts)
            imitation = ((mean - batch["label"]).square() * (1.0 / teacher_std.square())).mean()
            aux_loss = (aux - batch["aux_target"]).square().mean()
            loss = imitation + cfg.aux_coef * aux_loss
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(student.parameters(), cfg.max_grad_norm)
            optimizer.step()
            stats += torch.stack([loss.detach(), imitation.detach(), aux_loss.detach()])
            steps += 1
    return dict(zip(("loss/total", "loss/imitation", "loss/aux"), (stats / steps).tolist()))


def student_and_optimizer(cfg, seed=0):
    torch.manual_seed(seed)
    student = StudentPolicy({"depth": DEPTH, "proprio": PROPRIO}, ACTIONS, TINY_STUDENT)
    return student, torch.optim.Adam(student.parameters(), lr=3e-3)


def test_without_the_ppo_term_the_update_is_the_dagger_update():
    cfg = small_cfg(num_envs=4, num_minibatches=2, epochs=2, horizon=4, seq_len=2, ppo_coef=0.5)
    teacher_std = torch.full((ACTIONS,), 0.5)
    ref_student, ref_opt = student_and_optimizer(cfg)
    critic = ts.StudentCritic(tiny_teacher({"policy": CRITIC_OBS, "critic": CRITIC_OBS}))
    buf = synthetic_rollout(cfg, ref_student, critic)
    runs = {}
    for name in ("reference", "ppo_coef 0", "critic, PPO not started"):
        student, optimizer = student_and_optimizer(cfg)
        run_critic = copy.deepcopy(critic) if name == "critic, PPO not started" else None
        critic_opt = torch.optim.Adam(run_critic.parameters(), lr=cfg.critic_lr) if run_critic else None
        gen = torch.Generator().manual_seed(0)
        for _ in range(2):  # the second update also exercises Adam's moments
            if name == "reference":
                stats = dagger_update_before_ppo(student, optimizer, buf, teacher_std, cfg, gen)
            else:
                stats = ts.update(student, optimizer, buf, teacher_std, dataclasses.replace(
                    cfg, ppo_coef=0.0 if name == "ppo_coef 0" else 0.5), gen, run_critic, critic_opt, False)
        runs[name] = (student.state_dict(), stats, run_critic)
    ref_params, ref_stats, _ = runs["reference"]
    for name in ("ppo_coef 0", "critic, PPO not started"):
        params, stats, _ = runs[name]
        assert all(torch.equal(params[k], ref_params[k]) for k in ref_params), name  # bit for bit
        assert {k: stats[k] for k in ref_stats} == ref_stats, name
    assert set(runs["ppo_coef 0"][1]) == set(ref_stats)  # no PPO columns when it is off
    stats, trained_critic = runs["critic, PPO not started"][1:]
    # the critic learns meanwhile (so its values are the student's when the term joins); the PPO columns wait
    assert math.isfinite(stats["loss/value"]) and math.isnan(stats["loss/ppo"]) and math.isnan(stats["ppo/kl"])
    assert not torch.equal(trained_critic.value_head.weight, critic.value_head.weight)


def test_once_started_the_ppo_term_is_in_the_students_gradient():
    cfg = small_cfg(num_envs=4, ppo_coef=0.5)  # one epoch, one minibatch: the ratio is exactly the stored one's
    teacher_std = torch.full((ACTIONS,), 0.5)
    critic = ts.StudentCritic(tiny_teacher({"policy": CRITIC_OBS, "critic": CRITIC_OBS}))
    # the teacher is in eval mode; its critic's copy must train (cuDNN's RNN backward refuses an eval-mode RNN: the
    # first GPU run of the PPO term died at its first update, which the CPU's RNN allows)
    assert all(m.training for m in critic.trunk.modules())
    buf = synthetic_rollout(cfg, student_and_optimizer(cfg)[0], critic)
    out = {}
    for active in (False, True):
        student, optimizer = student_and_optimizer(cfg)
        run_critic = copy.deepcopy(critic)
        critic_opt = torch.optim.Adam(run_critic.parameters(), lr=cfg.critic_lr)
        log_std0 = student.log_std.detach().clone()
        stats = ts.update(student, optimizer, buf, teacher_std, cfg, torch.Generator().manual_seed(0), run_critic,
                          critic_opt, ppo_active=active)
        out[active] = (student, run_critic, stats, log_std0)
    off, on = out[False], out[True]
    # imitation and aux ignore sigma: only the surrogate moves log_std
    assert torch.equal(off[0].log_std, off[3])
    assert not torch.allclose(on[0].log_std, on[3])
    assert not torch.equal(on[0].action_mean.weight, off[0].action_mean.weight)
    stats = on[2]
    assert all(math.isfinite(stats[k]) for k in ("loss/ppo", "ppo/kl", "ppo/clip_frac", "loss/value"))
    assert stats["ppo/kl"] < 1e-6 and stats["ppo/clip_frac"] == 0.0  # stored log-probs = the student's own
    assert stats["loss/total"] == pytest.approx(stats["loss/imitation"] + cfg.aux_coef * stats["loss/aux"]
                                                + cfg.ppo_coef * stats["loss/ppo"], rel=1e-5)
    # the critic's step does not depend on the student's loss; its value normaliser took in the returns
    assert on[1].value_normalizer.count == critic.value_normalizer.count + cfg.horizon * cfg.num_envs
    assert all(torch.equal(a, b) for a, b in zip(on[1].state_dict().values(), off[1].state_dict().values()))


def test_the_ppo_term_starts_by_update_count_and_imitation_threshold():
    counters = lambda update, ema, started=None: {"update": update, "imitation_ema": ema, "ppo_started_at": started}
    cfg = ts.StudentCfg(ppo_coef=0.1, ppo_start_update=3)
    assert not ts.ppo_should_start(cfg, counters(2, 0.0)) and ts.ppo_should_start(cfg, counters(3, 9.0))
    assert not ts.ppo_should_start(dataclasses.replace(cfg, ppo_coef=0.0), counters(100, 0.0))
    thr = dataclasses.replace(cfg, ppo_start_imitation=0.5)
    assert not ts.ppo_should_start(thr, counters(10, 0.6)) and not ts.ppo_should_start(thr, counters(10, None))
    assert ts.ppo_should_start(thr, counters(10, 0.5)) and not ts.ppo_should_start(thr, counters(2, 0.1))
    assert ts.ppo_should_start(thr, counters(10, 5.0, started=7))  # latched: a later rise does not switch it off
    with pytest.raises(ValueError, match="action_noise"):
        small_cfg(ppo_coef=0.1, action_noise=False)


def test_collect_stores_what_the_ppo_term_needs(depth_env_small):
    env = depth_env_small
    cfg = small_cfg(ppo_coef=0.5)
    teacher = tiny_teacher(env.obs_dims)
    torch.manual_seed(0)
    student = StudentPolicy(env.obs_dims, env.num_actions, TINY_STUDENT)
    critic = ts.StudentCritic(teacher)
    buf = ts.make_buffer(cfg, env, student, critic)
    obs = env.reset()
    N = cfg.num_envs
    # the copy is the teacher's value function
    v_teacher = teacher.value(obs, teacher.initial_hidden(N))[0]
    assert torch.allclose(critic.value(obs, critic.initial_hidden(N))[0], v_teacher, atol=1e-6)
    cursor = {"obs": obs, "h_student": student.initial_hidden(N), "h_teacher": teacher.initial_hidden(N),
              "h_critic": critic.initial_hidden(N), "starts": torch.ones(N, dtype=torch.bool)}
    ts.collect(env, student, teacher, buf, cursor, cfg, critic)
    with torch.no_grad():  # re-evaluated from the stored data, as the update does (chunk 0: h0 is the zero state)
        L = cfg.seq_len
        mean, _ = student.sequence({"depth": buf["depth"][:L].float(), "proprio": buf["proprio"][:L]}, buf["h0"][0],
                                   buf["starts"][:L])
        value_n = critic.sequence({"critic": buf["critic_obs"]["critic"][:L]}, buf["critic_h0"][0], buf["starts"][:L])
    log_prob = gaussian_log_prob(buf["actions"][:L], mean, student.log_std)
    assert torch.allclose(log_prob, buf["log_probs"][:L], atol=1e-3)  # depth is stored as float16
    assert torch.allclose(critic.normalize_value(buf["values"][:L]), value_n, atol=1e-5)
    assert not torch.equal(buf["actions"], buf["actions"].clamp(-0.3, 0.3))  # noisy, unclipped samples stored
    assert torch.isfinite(buf["rewards"]).all() and buf["rewards"].abs().sum() > 0
    assert buf["acted"].any() and torch.isfinite(buf["last_value"]).all()
    # the rollout is data: no autograd history reaches the update through the buffer (collect runs under no_grad)
    stored = [v for v in buf.values() if torch.is_tensor(v)] + [v for d in buf.values() if isinstance(d, dict)
                                                                for v in d.values()]
    assert stored and not any(v.requires_grad for v in stored)


def test_a_staggered_start_keeps_held_back_worlds_fresh_for_the_student(depth_env_small):
    """train() starts (and resumes) with the worlds' first throws spread over an episode, as the teacher's does: a
    world whose throw is held back starts afresh at every step (stored as an episode start, with zero student,
    teacher and critic states), and its waiting steps stay out of the PPO term; a world thrown at once runs on."""
    env = depth_env_small
    cfg = small_cfg(ppo_coef=0.5)
    assert ts.StudentCfg().stagger_first_throws
    teacher = tiny_teacher(env.obs_dims)
    torch.manual_seed(0)
    student = StudentPolicy(env.obs_dims, env.num_actions, TINY_STUDENT)
    critic = ts.StudentCritic(teacher)
    buf = ts.make_buffer(cfg, env, student, critic)
    assert cfg.horizon < env.cfg.refresh_every  # one refresh at most falls in the rollout
    for seed in range(400):  # a draw with one world thrown at once and the other held back through the rollout
        env.gen.manual_seed(seed)
        cursor = ts.start_cursor(env, student, teacher, critic, stagger=True)
        held, thrown = env.throw_holds >= 2, ~env.waiting
        if held.any() and thrown.any():
            break
    else:
        pytest.fail("no draw in 400 seeds held one world back and threw the other at once")
    cursor = ts.collect(env, student, teacher, buf, cursor, cfg, critic)[0]
    assert buf["starts"][:, held].all(), "a held-back world's state is not kept fresh"
    assert not buf["acted"][:, held].any()
    for name in ("h_student", "h_teacher", "h_critic"):
        state = cursor[name]
        for h in (state.values() if isinstance(state, dict) else [state]):
            assert h[..., held, :].abs().max() == 0, name
    assert buf["h0"][..., held, :].abs().max() == 0
    assert not buf["starts"][1:, thrown].any(), "a thrown world's episode did not go on"
    assert buf["acted"][:, thrown].all()
    env.reset()  # the other tests' plain start


def test_update_after_a_ppo_checkpoint_equals_the_uninterrupted_update(depth_env_small, tmp_path):
    """Compared on a STORED rollout, as the teacher's resume test: the resumed run restarts its episodes and CPU
    physics need not be bit-deterministic; the update is. What it reads must all come from the checkpoint: student,
    critic (and its value normaliser), both Adams, the minibatch-shuffle RNG."""
    env = depth_env_small
    # 8 sequences in 2 minibatches: a wrong shuffle state gives another split
    cfg = small_cfg(ppo_coef=0.5, ppo_start_update=0, num_minibatches=2, horizon=8)
    teacher = tiny_teacher(env.obs_dims)
    teacher_std = torch.exp(teacher._log_std())

    def fresh(seed):
        torch.manual_seed(seed)
        student = StudentPolicy(env.obs_dims, env.num_actions, TINY_STUDENT)
        optimizer = torch.optim.Adam(student.parameters(), lr=cfg.lr)
        critic = ts.StudentCritic(teacher)
        return student, optimizer, critic, torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr), \
            torch.Generator().manual_seed(seed)

    student, optimizer, critic, critic_opt, gen = fresh(0)
    buf = ts.make_buffer(cfg, env, student, critic)
    N = cfg.num_envs
    cursor = {"obs": env.reset(), "h_student": student.initial_hidden(N), "h_teacher": teacher.initial_hidden(N),
              "h_critic": critic.initial_hidden(N), "starts": torch.ones(N, dtype=torch.bool)}
    cursor, _ = ts.collect(env, student, teacher, buf, cursor, cfg, critic)
    ts.update(student, optimizer, buf, teacher_std, cfg, gen, critic, critic_opt, ppo_active=True)
    student.proprio_normalizer.update(buf["proprio"])
    counters = {"update": 1, "env_steps": cfg.horizon * N, "wall_s": 1.0, "imitation_ema": 0.25, "ppo_started_at": 0,
                "lr_warmup_from": 0}
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, ts.make_checkpoint(cfg, student, optimizer, env, gen, counters, critic, critic_opt))

    ts.collect(env, student, teacher, buf, cursor, cfg, critic)
    rollout = copy.deepcopy(buf)
    stats = ts.update(student, optimizer, buf, teacher_std, cfg, gen, critic, critic_opt, ppo_active=True)

    student2, optimizer2, critic2, critic_opt2, gen2 = fresh(123)  # a fresh process: other init, other RNG
    got = ts.restore_checkpoint(load_checkpoint(path), str(path), student2, optimizer2, env, gen2, critic2, critic_opt2)
    assert got == counters
    stats2 = ts.update(student2, optimizer2, rollout, teacher_std, cfg, gen2, critic2, critic_opt2, ppo_active=True)
    assert stats2 == pytest.approx(stats, rel=1e-6, nan_ok=False)
    for a, b in ((student, student2), (critic, critic2)):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        for k in sa:
            assert torch.allclose(sa[k], sb[k], rtol=1e-6, atol=1e-7), k
    saved = load_checkpoint(path)
    assert not torch.allclose(saved["critic"]["value_head.weight"], critic.value_head.weight)  # it did update
    assert not torch.allclose(saved["student"]["log_std"], student.log_std)


def test_train_with_the_ppo_term_logs_it_and_resumes(depth_env_small, tmp_path, capsys):
    env = depth_env_small
    teacher = tiny_teacher(env.obs_dims)
    payload = {"config": {"gamma": 0.98, "reward_scale": 0.02}}  # the teacher run's constants
    cfg = ts.StudentCfg(name="ppo", log_dir=str(tmp_path), device="cpu", num_envs=2, num_minibatches=1, horizon=4,
                        seq_len=2, depth_width=DEPTH[2], depth_height=DEPTH[1], max_minutes=None, max_updates=2,
                        checkpoint_every=1, net=TINY_STUDENT, ppo_coef=0.5, ppo_start_update=1)
    first = ts.train(cfg, env=env, teacher=teacher, teacher_payload=payload)
    saved = load_checkpoint(first["checkpoint"])
    assert saved["ppo_started_at"] == 1 and {"critic", "critic_optimizer"} <= set(saved)
    assert saved["config"]["gamma"] == 0.98 and saved["config"]["reward_scale"] == 0.02  # None -> the teacher's
    # the command line of a resume: the saved run's settings are the defaults, flags given now override them
    resumed_cfg = ts.config_from_argv(["--resume", first["checkpoint"], "--max-updates", "3"])
    assert (resumed_cfg.num_envs, resumed_cfg.depth_width, resumed_cfg.seq_len, resumed_cfg.max_updates) == (2, 16, 2, 3)
    assert resumed_cfg.net == TINY_STUDENT and resumed_cfg.ppo_coef == 0.5 and resumed_cfg.device is None
    assert resumed_cfg.depth_camera_target == tuple(saved["config"]["depth_camera_target"])
    old = dict(saved, config={k: v for k, v in saved["config"].items() if k != "depth_camera_target"})
    save_checkpoint(str(tmp_path / "old.pt"), old)  # a student saved before the camera was levelled
    import scene
    assert ts.config_from_argv(["--resume", str(tmp_path / "old.pt")]).depth_camera_target == scene.CAMERA_TARGET_FIRST
    second = ts.train(dataclasses.replace(resumed_cfg, device="cpu"), env=env, teacher=teacher, teacher_payload=payload)
    assert second["update"] == 3
    with open(os.path.join(first["run_dir"], "progress.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["update"]) for r in rows] == [1, 2, 3]
    assert [float(r["ppo/active"]) for r in rows] == [0.0, 1.0, 1.0]
    assert math.isnan(float(rows[0]["loss/ppo"]))
    for r in rows[1:]:
        assert all(math.isfinite(float(r[k])) for k in ("loss/ppo", "ppo/kl", "ppo/clip_frac", "loss/value",
                                                        "loss/imitation_ema", "policy/std"))
    # the committed form: no Adam moments; it resumes with the weights, the critic's too, and counts on
    slim_dir = tmp_path / "committed"
    slim_dir.mkdir()
    ts.slim_checkpoint(second["checkpoint"], str(slim_dir / "student.pt"))
    slimmed = load_checkpoint(str(slim_dir / "student.pt"))
    full = load_checkpoint(second["checkpoint"])
    assert not set(ts.SLIM_DROPS) & set(slimmed) and slimmed["update"] == 3
    assert all(torch.equal(slimmed["critic"][k], full["critic"][k]) for k in full["critic"])
    capsys.readouterr()
    third = ts.train(dataclasses.replace(resumed_cfg, device="cpu", resume=str(slim_dir / "student.pt"), max_updates=4),
                     env=env, teacher=teacher, teacher_payload=payload)
    assert third["update"] == 4 and "holds no optimizer or critic_optimizer state" in capsys.readouterr().err
    # a fresh Adam warms up again from the resume: the first update after it at lr/100, not at the run's lr
    assert sorted(os.listdir(slim_dir)) == ["student.pt"]  # the run went to a folder of its own
    with open(os.path.join(third["run_dir"], "progress.csv"), newline="") as f:
        assert float(list(csv.DictReader(f))[-1]["lr"]) == pytest.approx(0.01 * cfg.lr)
    assert load_checkpoint(third["checkpoint"])["lr_warmup_from"] == 3
    assert {"optimizer", "critic_optimizer"} <= set(load_checkpoint(third["checkpoint"]))  # a run's own: whole again


def test_a_student_resumed_with_a_newer_teacher_takes_the_teachers_curricula(depth_env_small, tmp_path, capsys,
                                                                                request):
    """checkpoints/teacher.pt is replaced by a better teacher, then a committed student is resumed: it must train on
    the throws the new teacher reached, not on the old teacher's stages saved in the student's checkpoint."""
    env = depth_env_small
    env_state = env.state_dict()
    request.addfinalizer(lambda: env.load_state_dict(env_state))  # the module's env: put its curricula back
    teacher = tiny_teacher(env.obs_dims)
    old_teacher = {"config": {}, "env": {**env_state, "throw_stage": [0.1, 0.0]}}
    env.load_state_dict(old_teacher["env"])  # as make_env would have set it from the old teacher
    cfg = ts.StudentCfg(name="s", log_dir=str(tmp_path), device="cpu", num_envs=2, num_minibatches=1, horizon=4,
                        seq_len=2, depth_width=DEPTH[2], depth_height=DEPTH[1], max_minutes=None, max_updates=1,
                        checkpoint_every=1, net=TINY_STUDENT)
    first = ts.train(cfg, env=env, teacher=teacher, teacher_payload=old_teacher)
    assert load_checkpoint(first["checkpoint"])["env"]["throw_stage"] == pytest.approx([0.1, 0.0])
    new_teacher = {"config": {}, "env": {**env_state, "throw_stage": [0.8, 0.5]}}
    capsys.readouterr()
    second = ts.train(dataclasses.replace(cfg, max_updates=2, resume=first["checkpoint"]), env=env, teacher=teacher,
                      teacher_payload=new_teacher)
    assert second["update"] == 2 and "replace the resumed student's" in capsys.readouterr().err
    assert env.state_dict()["throw_stage"] == pytest.approx([0.8, 0.5])  # frozen there during the resumed update
    assert load_checkpoint(second["checkpoint"])["env"]["throw_stage"] == pytest.approx([0.8, 0.5])


def test_a_student_resumed_past_its_time_budget_says_so_instead_of_ending_silently(depth_env_small, tmp_path,
                                                                                     capsys, request):
    """--max-minutes counts the whole run, resumes included: a resume whose run has used it up trains nothing, and
    says which flag to raise (the fifty-seventh session's CPU resume of the committed student ended without a word)."""
    env = depth_env_small
    env_state = env.state_dict()
    request.addfinalizer(lambda: env.load_state_dict(env_state))
    teacher, payload = tiny_teacher(env.obs_dims), {"config": {}, "env": env_state}
    cfg = ts.StudentCfg(name="s", log_dir=str(tmp_path), device="cpu", num_envs=2, num_minibatches=1, horizon=4,
                        seq_len=2, depth_width=DEPTH[2], depth_height=DEPTH[1], max_minutes=None, max_updates=1,
                        checkpoint_every=1, net=TINY_STUDENT)
    first = ts.train(cfg, env=env, teacher=teacher, teacher_payload=payload)
    capsys.readouterr()
    spent = ts.train(dataclasses.replace(cfg, max_updates=2, max_minutes=1e-9, resume=first["checkpoint"]), env=env,
                     teacher=teacher, teacher_payload=payload)
    assert spent["update"] == 1
    err = capsys.readouterr().err
    assert "nothing to train; raise --max-minutes" in err and "--max-minutes 1e-09" in err


def test_the_student_trains_on_the_teachers_env_settings(depth_env_small):
    """A teacher trained with --env.<field> choices: the student's env takes them over, with its depth camera on and
    the curricula frozen at the teacher's stages."""
    from env import CatchEnvCfg

    teacher_env_cfg = dataclasses.replace(depth_env_small.cfg, depth=False, speed=(0.5, 3.0), obs_latency_steps=(2, 3))
    payload = {"config": {"env": dataclasses.asdict(teacher_env_cfg)}, "env": depth_env_small.state_dict()}
    cfg = small_cfg()
    env = ts.make_env(cfg, payload)
    assert env.cfg.speed == (0.5, 3.0) and env.cfg.obs_latency_steps == (2, 3)
    assert env.cfg.manifest == teacher_env_cfg.manifest
    assert env.cfg.depth and (env.cfg.depth_height, env.cfg.depth_width) == DEPTH[1:]
    assert not env.cfg.throw_curriculum and not env.cfg.object_curriculum
    assert env.throw_stage == depth_env_small.throw_stage
    # the camera's aim is the student's own, not the teacher's: a teacher saved before the aim existed keeps its
    # start poses (env.saved_env_cfg) but the student still gets today's level camera
    assert tuple(env.cfg.depth_camera_target) == CatchEnvCfg().depth_camera_target
    old = ts.make_env(cfg, {"env": depth_env_small.state_dict()})  # a checkpoint without env settings: the defaults
    assert old.cfg.speed == CatchEnvCfg().speed
    assert tuple(old.cfg.depth_camera_target) == CatchEnvCfg().depth_camera_target


def test_a_student_with_the_objects_position_in_its_proprio_is_evaluated_with_it(depth_env_small, tmp_path):
    """--proprio-object oracle_vel (or detect, detect_vel, oracle): the student's env appends the object's numbers to
    obs["proprio"]; the checkpoint remembers it, so evaluate.py builds the same inputs, and an env without them is a
    clear error."""
    from evaluate import CheckpointError, load_student

    payload = {"config": {"env": dataclasses.asdict(dataclasses.replace(depth_env_small.cfg, depth=False))},
               "env": depth_env_small.state_dict()}
    cfg = ts.StudentCfg(name="oracle", log_dir=str(tmp_path), device="cpu", num_envs=2, num_minibatches=1, horizon=4,
                        seq_len=2, depth_width=DEPTH[2], depth_height=DEPTH[1], max_minutes=None, max_updates=1,
                        checkpoint_every=1, net=TINY_STUDENT, proprio_object="oracle_vel")
    env = ts.make_env(cfg, payload)
    base = depth_env_small.obs_dims["proprio"]
    assert env.obs_dims["proprio"] == base + 8
    obs = env.reset()
    for _ in range(12):  # into the throw (a refresh every 8 steps)
        obs, *_ = env.step(torch.zeros(env.num_envs, env.num_actions))
    thrown = env.obs_field(obs["policy"], "thrown")
    assert thrown.any()
    assert torch.equal(obs["proprio"][:, base:base + 3], env.obs_field(obs["policy"], "obj_pos"))
    assert torch.equal(obs["proprio"][:, base + 4:base + 7], env.obs_field(obs["policy"], "obj_vel") * thrown)
    assert torch.equal(obs["proprio"][:, base + 3:base + 4], thrown) and torch.equal(obs["proprio"][:, -1:], thrown)
    result = ts.train(cfg, env=env, teacher=tiny_teacher(env.obs_dims), teacher_payload=payload)
    policy = load_student(result["checkpoint"], "cpu")
    assert policy.env_overrides()["proprio_object"] == "oracle_vel"
    policy.check_env(env)
    with pytest.raises(CheckpointError, match="proprio"):
        policy.check_env(depth_env_small)
