"""docs/student_aux_diagnosis.py --imitation: its tables say what they claim (the numbers the student notes quote).

The tables are arithmetic over recorded actions, so they are checked on actions built to have known answers: a student
that matches the teacher's action as the env applies it has no applied gap, however far past the clamp the teacher's
means go, and a teacher that moves by a known step every step reads that step as its step-to-step change."""

import os
import re
import sys

import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs"))
import student_aux_diagnosis as diag  # noqa: E402

ACTIONS = 22  # 6 arm + 16 hand


def assert_refused(main, argv: list[str], says: str, capsys) -> None:
    """A docs script's bad input: exit status 2 and the reason on stderr (argparse's p.error)."""
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert says in capsys.readouterr().err


def table_row(text: str, name: str) -> list[str]:
    line = next(line for line in text.splitlines() if line.startswith(name + " "))
    return line[len(name):].split()


def test_imitation_table_separates_what_the_clamp_hides(capsys):
    torch.manual_seed(0)
    M = 400
    label = torch.rand(M, ACTIONS) * 1.6 - 0.8  # inside the clamp...
    label[:, 0] = 2.0  # ...but for one arm dimension past it
    label[:, 10] = -3.0  # and one hand dimension
    action = label.clamp(-1.0, 1.0)  # the student does exactly what the env applies of the teacher
    teacher_std = torch.full((ACTIONS,), 0.5)
    dist = torch.linspace(0.05, 2.5, M)
    mode = torch.arange(M) % 2
    flying = torch.ones(M, dtype=torch.bool)
    diag.imitation_table(action, label, teacher_std, dist, mode, flying)
    row = table_row(capsys.readouterr().out, "all")
    steps, rms, loss, arm_share, hand_share, outside, rms_applied, loss_applied = row
    assert int(steps) == M
    arm_rms, hand_rms = map(float, rms.split("/"))
    assert abs(arm_rms - (1.0 / 6) ** 0.5) < 1e-3  # one arm dim off by 1 of 6
    assert abs(hand_rms - (4.0 / 16) ** 0.5) < 1e-3  # one hand dim off by 2 of 16
    assert abs(float(loss) - (1 + 4) / 0.25 / ACTIONS) < 0.01  # squared gap / sigma^2, mean over dims
    assert arm_share == "20%" and hand_share == "80%"
    out_arm, out_hand = (int(v.rstrip("%")) for v in outside.split("/"))
    assert out_arm == round(100 / 6) and out_hand == round(100 / 16)
    assert rms_applied == "0.000/0.000" and float(loss_applied) == 0.0


def test_smoothness_table_reads_a_known_step(capsys):
    T, W = 40, 3
    ramp = (torch.arange(T, dtype=torch.float32) * 0.01 - 0.2).view(T, 1, 1).expand(T, W, ACTIONS)
    teacher = ramp.clone()
    student = torch.zeros(T, W, ACTIONS)  # still
    began = torch.zeros(T, W, dtype=torch.bool)
    began[0] = True
    flying = torch.ones(T, W, dtype=torch.bool)
    diag.smoothness_table(student, teacher, began, flying)
    out = capsys.readouterr().out
    change = re.search(r"step-to-step change student (\S+), teacher (\S+);", out)
    assert change.group(1) == "0.000/0.000" and change.group(2) == "0.010/0.010"
    # a ramp is its own centred running mean away from the ends: the teacher's gap to it is small, the student's not
    gap_to_mean = re.search(r"the teacher - its running mean (\S+)", out).group(1)
    assert all(float(v) < 0.005 for v in gap_to_mean.split("/"))


def test_train_catches_refuses_bad_input_before_building_anything(capsys, tmp_path):
    """docs/student_train_catches.py: a missing checkpoint, a non-positive sigma or too few rollouts to count any is
    one clear line on stderr and exit status 2, before the (minutes-long) env build."""
    import student_train_catches as catches
    missing = str(tmp_path / "nope.pt")
    for argv, says in ((["--checkpoint", missing], f"no such checkpoint: {missing}"),
                       (["--teacher", missing], f"no such checkpoint: {missing}"),
                       (["--action-std", "0"], "--action-std must be > 0"),
                       (["--snap", "1.5"], "--snap must be in (0, 1]"),
                       (["--snap-only", "arm"], "--snap-only needs --snap"),
                       (["--rollouts", str(catches.WARMUP_ROLLOUTS)], "--rollouts must exceed")):
        assert_refused(catches.main, argv, says, capsys)


def test_tables_split_each_mode_into_distance_bands(capsys):
    """Both tables' rows: every mode's thrown steps, then its distance bands, which partition them."""
    M = 200
    dist = torch.linspace(0.0, 2.99, M)
    mode = torch.arange(M) % 2
    flying = torch.ones(M, dtype=torch.bool)
    subsets = list(diag.mode_band_subsets(dist, mode, flying))
    assert [name for name, _, is_band in subsets if not is_band] == list(diag.MODE_NAMES)
    for m, name in enumerate(diag.MODE_NAMES):
        bands = [sel for row, sel, is_band in subsets if is_band and row.startswith(f"  {name} ")]
        assert len(bands) == len(diag.DIST_BANDS_M) - 1
        assert torch.equal(torch.stack(bands).sum(0), (mode == m).long())  # each step of the mode in one band
    label = torch.rand(M, ACTIONS)
    diag.imitation_table(label, label, torch.ones(ACTIONS), dist, mode, flying)
    out = capsys.readouterr().out
    assert int(table_row(out, "  overhand 0.0-0.3 m")[0]) == int(((mode == 1) & (dist < 0.3)).sum())


def test_action_agreement_tells_a_student_on_the_bound_from_one_just_inside(tmp_path, capsys):
    """docs/student_action_agreement.py: where the teacher's action is past the bound, a student whose action the env
    clamps onto the same bound has no applied error and counts as on it; one that stops at 0.9 is 0.1 off and not on
    it; inside the bound the plain difference counts. Bad input is one clear line and exit status 2."""
    import student_action_agreement as agree
    groups = {"arm": [0, 1], "hand": [2, 3]}
    teacher = torch.tensor([[2.5, -3.0, 0.5, 1.5], [0.2, -0.4, 0.0, 1.2]])
    past_bound_student = torch.tensor([[1.7, -1.0, 0.3, 4.0], [0.2, -0.1, 0.1, 1.0]])
    stats = {g: agree.summarise(v) for g, v in agree.agreement_stats(past_bound_student, teacher, groups).items()}
    assert stats["arm"]["applied_err_past"] == 0.0 and stats["arm"]["on_bound_when_past"] == 1.0
    assert stats["arm"]["applied_err_inside"] == pytest.approx((0.0 + 0.3) / 2)
    assert stats["hand"]["past_fraction"] == 0.5 and stats["hand"]["on_bound_when_past"] == 1.0
    inside_student = past_bound_student.clone()
    inside_student[:, [0, 1, 3]] = torch.tensor([[0.9, -0.9, 0.9], [0.2, -0.1, 0.9]])
    stats = {g: agree.summarise(v) for g, v in agree.agreement_stats(inside_student, teacher, groups).items()}
    assert stats["arm"]["applied_err_past"] == pytest.approx(0.1) and stats["arm"]["on_bound_when_past"] == 0.0
    assert stats["hand"]["applied_err_past"] == pytest.approx(0.1) and stats["hand"]["on_bound_when_past"] == 0.0
    assert stats["arm"]["toward_bound_when_past"] == {"<0": 0.0, "0-0.5": 0.0, "0.5-0.8": 0.0, "0.8-0.95": 1.0,
                                                      ">=0.95": 0.0}  # both at 0.9 toward their bounds
    wrong_way = agree.agreement_stats(-past_bound_student, teacher, groups)["arm"]
    assert agree.summarise(wrong_way)["toward_bound_when_past"]["<0"] == 1.0
    missing = str(tmp_path / "nope.pt")
    for argv, says in ((["--students", missing], f"no such checkpoint: {missing}"),
                       (["--act", "other.pt"], "must be one of --students"),
                       (["--rollouts", str(agree.WARMUP_ROLLOUTS)], "--rollouts must exceed")):
        assert_refused(agree.main, argv, says, capsys)
    # students whose envs differ cannot act on one env's observations: refused before any scene is built
    plain, detecting = str(tmp_path / "plain.pt"), str(tmp_path / "detecting.pt")
    torch.save({"config": {}}, plain)
    torch.save({"config": {"proprio_object": "detect"}}, detecting)
    assert_refused(agree.main, ["--students", plain, detecting], "cannot share observations", capsys)


def test_a_snapped_student_puts_near_bound_means_on_the_bound():
    """docs/student_train_catches.py --snap: means at least the threshold from 0 go to +-1, the rest and the
    student's other outputs (aux estimate, recurrent state, log std) are untouched."""
    import student_train_catches as catches

    class FixedStudent:
        log_std = torch.full((5,), -1.0)

        def step(self, obs, hidden):
            return torch.tensor([[0.79, 0.8, -0.95, 0.3, 1.4]]), torch.ones(1, 3), hidden + 1

    snapped = catches.SnappedStudent(FixedStudent(), 0.8)
    mean, aux, hidden = snapped.step({}, torch.zeros(1, 4))
    assert torch.equal(mean, torch.tensor([[0.79, 1.0, -1.0, 0.3, 1.0]]))
    assert torch.equal(aux, torch.ones(1, 3)) and torch.equal(hidden, torch.ones(1, 4))
    assert torch.equal(snapped.log_std, torch.full((5,), -1.0))
    mean, _, _ = catches.SnappedStudent(FixedStudent(), 0.8, slice(0, 2)).step({}, torch.zeros(1, 4))  # "arm" only
    assert torch.equal(mean, torch.tensor([[0.79, 1.0, -0.95, 0.3, 1.4]]))


def test_student_log_plot_smooths_over_trailing_updates_and_refuses_other_logs(tmp_path, capsys):
    """docs/plot_student_logs.py: the success curve is a trailing mean (the first points average what there is);
    a CSV that is not a train_student.py log, or a run given without its label, is one clear error."""
    import plot_student_logs as plot
    assert plot.smooth([1.0, 2.0, 3.0, 5.0], 2) == [1.0, 1.5, 2.5, 4.0]
    teacher_log = tmp_path / "teacher.csv"
    teacher_log.write_text("update,success_rate\n1,0.5\n")
    with pytest.raises(SystemExit, match="no loss/imitation column"):
        plot.read_log(str(teacher_log))
    assert_refused(plot.main, ["--out", str(tmp_path / "x.png"), str(teacher_log)], "give LABEL=CSV", capsys)
    student_log = tmp_path / "student.csv"
    student_log.write_text("update,success_rate,loss/imitation\n1,,3.0\n2,0.25,2.5\n3,0.5,2.0\n")
    assert plot.read_log(str(student_log)) == {"update": [2.0, 3.0], "success_rate": [0.25, 0.5],
                                               "loss/imitation": [2.5, 2.0]}
    plot.main(["--out", str(tmp_path / "runs.png"), f"a={student_log}"])
    assert (tmp_path / "runs.png").stat().st_size > 0


def test_the_teachers_part_replaces_the_students_on_the_same_step_and_only_near_the_palm_if_asked(capsys):
    """docs/student_train_catches.py --teacher-takes hand [--teacher-within M]: the env is stepped with the student's
    arm and the teacher's hand action of that step (the label collect has just asked for); with a distance, the
    teacher's only where the object is that near the palm."""
    import student_train_catches as catches

    class FixedTeacher:
        def act_deterministic(self, obs, hidden):
            return torch.full((2, 4), 0.7), hidden

    class FixedStudent:
        def step(self, obs, hidden):
            return torch.full((2, 4), -0.2), torch.zeros(2, 3), hidden

    class Env:  # the object 0.1 m from the palm in world 0, 1 m in world 1
        @staticmethod
        def obs_field(policy_obs, name):
            assert name == "obj_minus_palm"
            return policy_obs

    obs = {"policy": torch.tensor([[0.1, 0.0, 0.0], [0.0, 1.0, 0.0]])}
    teacher = catches.RecordingTeacher(FixedTeacher())
    teacher.act_deterministic(obs, None)
    mean, _, _ = catches.TeacherPartStudent(FixedStudent(), teacher, slice(2, 4), Env()).step(obs, None)
    assert torch.equal(mean, torch.tensor([[-0.2, -0.2, 0.7, 0.7]] * 2))
    mean, _, _ = catches.TeacherPartStudent(FixedStudent(), teacher, slice(2, 4), Env(), within_m=0.3).step(obs, None)
    assert torch.equal(mean, torch.tensor([[-0.2, -0.2, 0.7, 0.7], [-0.2, -0.2, -0.2, -0.2]]))
    mean, _, _ = catches.TeacherPartStudent(FixedStudent(), teacher, slice(2, 4), Env(), beyond_m=0.3).step(obs, None)
    assert torch.equal(mean, torch.tensor([[-0.2, -0.2, -0.2, -0.2], [-0.2, -0.2, 0.7, 0.7]]))
    assert_refused(catches.main, ["--teacher-within", "0.3"], "--teacher-within needs --teacher-takes", capsys)
    assert_refused(catches.main, ["--teacher-takes", "arm", "--teacher-within", "0.3", "--teacher-beyond", "0.6"],
                   "not both", capsys)
    assert_refused(catches.main, ["--teacher-takes", "hand", "--snap", "0.8"], "give one", capsys)


def test_palm_lobs_friction_refuses_what_it_cannot_mean(capsys):
    """docs/overhand_diagnosis.py --friction: a mu outside (0, 2], or without --palm-lobs (the only part that takes
    it), is one clear line and exit status 2 before any env is built."""
    import overhand_diagnosis
    for argv, says in ((["--palm-lobs", "--friction", "0"], "--friction must lie in (0, 2], got 0"),
                       (["--palm-lobs", "--friction", "2.5"], "--friction must lie in (0, 2], got 2.5"),
                       (["--friction", "0.5"], "--friction needs --palm-lobs")):
        assert_refused(overhand_diagnosis.main, argv, says, capsys)


def test_hand_squeeze_counts_only_the_in_hand_steps_and_keeps_the_policys_attributes():
    """docs/hand_squeeze.py: the squeeze is read on the steps the object is held (an open hand swinging its fingers
    does not count), a joint at the 0.93 N m limit counts as at the limit, and the recording wrapper leaves
    evaluate.py what it reads off the policy (last_mean)."""
    import hand_squeeze as hs
    torques = torch.zeros(3, 2, 16)
    torques[0] = 0.9  # a step with nothing in the hand: large torques that must not count
    torques[1, 0, :8] = -hs.EFFORT_LIMIT  # held: half the joints at the limit (sign does not matter), half idle
    torques[2, 1, :] = 0.2
    in_hand = torch.tensor([[False, False], [True, False], [False, True]])
    stats = hs.squeeze_stats(torques, in_hand)
    assert stats["steps"] == 2 and stats["at_limit"] == pytest.approx(8 / 32)
    assert stats["mean"] == pytest.approx((8 * 0.93 + 16 * 0.2) / 32, rel=1e-5)
    assert stats["per_joint"][0] == pytest.approx((0.93 + 0.2) / 2, rel=1e-5)
    assert hs.squeeze_stats(torques, torch.zeros(3, 2, dtype=torch.bool)) == {"steps": 0}
    actions = torch.ones(3, 2, 16)  # every action at +1 on the unheld step, which must not count
    actions[1, 0, hs.CLOSING[:3]] = 0.5  # held: 3 of the 13 closing joints short of the bound
    actions[2, 1, 1] = -1.0  # an MCP side joint: not a closing joint, whatever it does
    assert hs.squeeze_stats(torques, in_hand, actions)["closing_at_bound"] == pytest.approx(23 / 26)
    means = torch.full((3, 2, 16), -3.0)  # past the open bound everywhere, the unheld step included
    means[2, 1, 8] = 0.0  # the ring MCP of one held world-step inside the range
    stats = hs.squeeze_stats(torques, in_hand, actions, means)
    assert stats["past_open_per_joint"][8] == pytest.approx(0.5) and stats["past_open_per_joint"][0] == 1.0
    assert stats["action_per_joint"][hs.CLOSING[0]] == pytest.approx(0.75) and stats["action_per_joint"][1] == 0.0

    class Policy:
        last_mean = "means"  # not a tensor: recorded as no means

        def __call__(self, obs, env, starts):
            return torch.zeros(2, 22)

    class Env:
        actuator_force = torch.ones(2, 22)
        held_steps = torch.tensor([0, 3])
        waiting = torch.tensor([True, False])  # world 0 waits for its throw, world 1 was thrown at the reset

    env = Env()
    recorded = hs.Recorded(Policy())
    ended = torch.tensor  # run_episodes' starts: the last step's done (all True at the first call)
    assert (recorded(None, env, ended([True, True])) == 0).all() and recorded.last_mean == "means"
    assert recorded.actions[0].shape == (2, 16) and recorded.means == []
    assert recorded.torques[0].shape == (2, 16) and recorded.in_hand[0].tolist() == [False, True]
    env.waiting = torch.tensor([False, True])  # world 0 thrown (its episode 0), world 1's episode ended
    recorded(None, env, ended([False, True]))
    env.waiting = torch.tensor([False, False])  # world 1's second throw (its episode 1)
    recorded(None, env, ended([False, False]))
    recorded(None, env, ended([True, False]))  # world 0 ended and was thrown again in the same step (its episode 1)
    assert [e.tolist() for e in recorded.episode] == [[-1, 0], [0, 0], [0, 1], [1, 1]]


def test_hand_squeeze_splits_the_in_hand_steps_by_how_their_episode_ended():
    """docs/hand_squeeze.py: each in-hand step counts toward the outcome of the episode it belongs to (evaluate.py's
    record of that world and world_episode); a step of an episode evaluate.py did not count, or before a world's
    first throw, counts toward none."""
    import hand_squeeze as hs
    hold_steps = 4
    torques = torch.zeros(4, 2, 16)
    torques[0, 0], torques[1, 0] = 0.5, 0.7  # world 0, its episode 0: held (caught)
    torques[2, 0] = 0.1  # world 0, its episode 1: held a moment, then lost (slipped)
    torques[:, 1] = 0.3  # world 1: steps of an uncounted episode, and of none
    in_hand = torch.ones(4, 2, dtype=torch.bool)
    in_hand[3, 0] = False
    episode = torch.tensor([[0, -1], [0, -1], [1, 2], [1, 2]])
    records = {"world": np.array([0, 0]), "world_episode": np.array([0, 1]), "success": np.array([True, False]),
               "blowup": np.array([False, False]), "touched": np.array([True, True]),
               "held_max": np.array([hold_steps, 1]), "in_hand": np.array([True, True])}
    split = hs.squeeze_by_outcome(torques, in_hand, episode, records, hold_steps)
    assert split["success"]["steps"] == 2 and split["success"]["mean"] == pytest.approx(0.6, rel=1e-5)
    assert split["slipped"]["steps"] == 1 and split["slipped"]["mean"] == pytest.approx(0.1, rel=1e-5)
    assert split["dropped_during_hold"] == {"steps": 0}
    records["held_max"] = np.array([hold_steps, hold_steps // 2])  # in hand for half the hold: a drop, not a slip
    split = hs.squeeze_by_outcome(torques, in_hand, episode, records, hold_steps)
    assert split["dropped_during_hold"]["steps"] == 1 and split["slipped"] == {"steps": 0}
    # each episode's first k in-hand steps: counted afresh in every episode of a world, gaps skipped
    in_hand = torch.tensor([[1, 0], [1, 1], [0, 1], [1, 1], [1, 1], [1, 0]], dtype=torch.bool)
    episode = torch.tensor([[0, 0], [0, 0], [0, 0], [1, 0], [1, 0], [1, 1]])
    assert hs.first_in_hand(in_hand, episode, 1).T.tolist() == [[True, False, False, True, False, False],
                                                                [False, True, False, False, False, False]]
    assert hs.first_in_hand(in_hand, episode, 2).T.tolist() == [[True, True, False, True, True, False],
                                                                [False, True, True, False, False, False]]


def test_squeeze_bias_shuts_only_the_closing_joints_of_worlds_holding_the_object(capsys):
    """docs/hand_squeeze.py --squeeze-bias: a world holding its object gets its closing hand joints raised by the bias
    (clamped to the action's range), the MCP side joints and the arm untouched; a world with nothing in the hand gets
    the policy's action as it was; bad flags fail before anything is built."""
    import hand_squeeze as hs
    action = torch.zeros(2, 22)
    action[0, 6] = 0.9  # index MCP flexion near the bound: the bias may only take it to 1

    class Policy:
        last_mean = "means"

        def __call__(self, obs, env, starts):
            return action.clone()

    class Env:
        held_steps = torch.tensor([5, 0])

    squeezed = hs.Squeezed(Policy(), 0.3, "all")
    out = squeezed(None, Env(), None)
    assert squeezed.last_mean == "means"
    closing = [6 + j for j, q in enumerate(hs.scene.HAND_CLOSED) if q > 0]
    side = [6 + j for j in (1, 5, 9)]  # the three fingers' MCP side joints, which HAND_CLOSED leaves at 0
    assert out[0, 6] == pytest.approx(1.0) and torch.allclose(out[0, closing[1:]], torch.full((12,), 0.3))
    assert (out[0, side] == 0).all() and (out[0, :6] == 0).all() and (out[1] == 0).all()
    ring = hs.Squeezed(Policy(), 0.5, "ring")(None, Env(), None)
    assert ring[0].nonzero().flatten().tolist() == [6, 14, 16, 17]  # the index MCP's 0.9, then ring mcp, pip, dip
    for argv, message in ((["--squeeze-bias", "3"], "in (0, 2]"), (["--squeeze-bias", "x"], "a number"),
                          (["--squeeze-bias", "0.3", "--squeeze-joints", "pinky"], "one of all"),
                          (["--squeeze-joints", "ring"], "without --squeeze-bias"),
                          (["--squeeze-bias", "0.3", "--palm-lobs"], "scripted hand")):
        with pytest.raises(SystemExit, match=re.escape(message)):
            hs.main(list(argv))
    argv = ["--squeeze-bias", "0.3", "--squeeze-joints", "ring", "--device", "cpu"]
    assert hs.pop_squeeze(argv) == (0.3, "ring") and argv == ["--device", "cpu"]


def test_memory_window_acts_on_exactly_the_last_k_observations():
    """docs/memory_horizon.py: with a window of K, every action is the one the plain policy would take had it seen
    only the episode's last K observations from a zero state (the whole episode while it is shorter than K), episode
    starts included; a window longer than the episodes is the plain policy. A fresh untrained GRU and random
    observations: nothing here depends on the simulator."""
    import evaluate as ev
    import memory_horizon as mh
    from models import ActorCritic, reset_hidden
    torch.manual_seed(0)
    N, steps, K = 3, 14, 4
    agent = ActorCritic({"policy": 5, "critic": 3}, 2).eval()
    obs_seq = torch.randn(steps, N, 5)
    starts_seq = torch.zeros(steps, N, dtype=torch.bool)
    starts_seq[0] = True
    starts_seq[6, 1] = True  # world 1 begins a new episode mid-way
    starts_seq[9, 2] = True

    class Env:
        num_envs = N

    def run(policy):
        return torch.stack([policy.mean({"policy": obs_seq[t]}, Env(), starts_seq[t]) for t in range(steps)])

    windowed = run(mh.WindowedMemory(ev.RecurrentPolicy(agent), K))
    plain = run(ev.RecurrentPolicy(agent))
    long_window = run(mh.WindowedMemory(ev.RecurrentPolicy(agent), steps + 1))
    assert torch.allclose(long_window, plain, atol=1e-6)
    for n in range(N):
        episode_start = 0
        for t in range(steps):
            if starts_seq[t, n]:
                episode_start = t
            first = max(episode_start, t - K + 1)
            hidden = agent.initial_hidden(1)
            with torch.no_grad():
                for u in range(first, t + 1):
                    action, hidden = agent.act_deterministic({"policy": obs_seq[u, n:n + 1]}, hidden)
            assert torch.allclose(windowed[t, n], action[0], atol=1e-6), (n, t)
    assert not torch.allclose(windowed, plain, atol=1e-4)  # the window did cut something
    written = {}  # the report says it was the windowed policy, not a plain evaluate.py run
    mh.marking(lambda res, out: written.update(res), 8, ["--out", "/tmp/w8"])({"meta": {"command": "python evaluate.py"}},
                                                                              "/tmp/w8")
    assert written["meta"] == {"command": "python docs/memory_horizon.py --window 8 --out /tmp/w8", "memory_window": 8}
    with pytest.raises(SystemExit, match="whole number"):
        mh.main(["--window", "many"])
    with pytest.raises(SystemExit, match=">= 0"):
        mh.main(["--window", "-3"])


def test_slip_exit_names_the_side_of_the_hand_each_lost_object_left_through():
    """docs/slip_exit.py: a lost object's exit is its episode's last step out of the hold sphere after a step in it
    (not a step of the next episode), read in the palm's frame: a palm rotated half a turn about its normal sends an
    object that leaves along world +x out past the wrist, not the fingertips; an episode that ends in hand has no exit."""
    import slip_exit as se
    # the palm frame: a palm turned 180 deg about z sees world +x as its -x, world +y as its -y
    half_turn = torch.tensor([0.0, 0.0, 1.0, 0.0])
    assert torch.allclose(se.palm_frame(half_turn, torch.tensor([1.0, 2.0, 3.0])), torch.tensor([-1.0, -2.0, 3.0]),
                          atol=1e-6)
    sides = se.exit_side(torch.tensor([[0.0, 0.0, 0.2], [0.0, 0.0, -0.2], [0.2, 0.05, 0.0], [-0.2, 0.0, 0.1],
                                       [0.0, -0.2, 0.0], [0.01, 0.2, -0.1]]))
    assert [se.SIDES[i] for i in sides] == list(se.SIDES)
    hold_steps = 6
    # world 0: episode 0 in hand on steps 1-2, out on 3 (a slip out past the fingertips), in again 4, out 5 (the last
    # exit: off the palm face); world 1: episode 0 in hand until its last step 2, episode 1 from step 3 (out): the
    # change of episode is no exit; world 2: its episode ends in hand (never seen to leave)
    in_hand = torch.tensor([[0, 0, 0], [1, 1, 1], [1, 1, 1], [0, 0, 1], [1, 0, 1], [0, 0, 1]], dtype=torch.bool)
    episode = torch.tensor([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0]])
    last = se.last_exits(in_hand, episode)
    assert last.tolist() == [[5, -1], [-1, -1], [-1, -1]]
    offsets = torch.zeros(6, 3, 3)
    offsets[3, 0] = torch.tensor([0.13, 0.0, 0.02])  # the first exit, past the fingertips
    offsets[4, 0] = torch.tensor([0.0, 0.0, 0.10])
    offsets[5, 0] = torch.tensor([0.0, 0.02, 0.13])  # the last: off the face, moving up
    gravity = torch.tensor([0.0, 0.0, -1.0]).expand(6, 3, 3)  # a palm facing up: gravity into the palm
    records = {"world": np.array([0, 1, 2]), "world_episode": np.array([0, 0, 0]), "mode": np.array([0.0, 0.0, 0.0]),
               "success": np.array([False, False, False]), "blowup": np.array([False, False, False]),
               "touched": np.array([True, True, True]), "held_max": np.array([2, 2, 5]),
               "in_hand": np.array([True, True, True])}
    table = se.exit_table(in_hand, episode, offsets, gravity, records, hold_steps)
    slipped = table["underhand slipped"]
    assert slipped["episodes"] == 2 and slipped["no_exit"] == 1 and slipped["with_gravity"] == 0
    assert slipped["sides"]["palm face (+z)"] == 1 and sum(slipped["sides"].values()) == 1
    dropped = table["underhand dropped_during_hold"]  # world 2: held 5 of 6 steps, a drop; it never left
    assert dropped["episodes"] == 1 and dropped["no_exit"] == 1
    assert table["overhand slipped"]["episodes"] == 0
    # falling out of a palm that faces down counts as with gravity
    table = se.exit_table(in_hand, episode, offsets, -gravity, records, hold_steps)
    assert table["underhand slipped"]["with_gravity"] == 1
    # where they sat: each episode's first in-hand step, split by the object's size
    offsets[1, 0] = torch.tensor([0.0, 0.0, 0.05])
    offsets[1, 1] = torch.tensor([0.0, 0.0, 0.08])
    records["scale"] = np.array([1.0, 1.3, 1.65])
    seated = se.sitting(in_hand, episode, offsets, records, hold_steps, 1)
    assert seated["underhand x0.8-1.0 slipped"]["steps"] == 1
    assert seated["underhand x0.8-1.0 slipped"]["mean_offset"][2] == pytest.approx(0.05)
    assert seated["underhand x1.15-1.65 slipped"]["mean_offset"][2] == pytest.approx(0.08)
    assert seated["underhand x1.15-1.65 dropped_during_hold"]["steps"] == 1  # world 2, its first in-hand step
    assert seated["overhand x0.8-1.0 success"] == {"steps": 0, "mean_offset": None}
