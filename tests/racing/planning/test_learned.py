"""The learned decision layer in the loop: the reward and transitions of D (S7.4) against
hand-computed answers, the exploring behaviour, and the deployed policy's file format."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from racing.planning.decision import Decision, RuleDecisionPolicy
from racing.planning.learned import (
    Cycle,
    ExploringPolicy,
    LearnedDecisionPolicy,
    RewardSettings,
    episode_transitions,
    load_actor,
    macro_reward,
    save_actor,
)
from racing.planning.policy import MeanActor
from racing.planning.policy_state import STATE_DIM, action_from_decision, decision_from_action
from tests.racing.planning.test_planner import REF, TRACK, on_line

L = 3000.0


def _cycle(s: float, opp: dict[int, float], eta: float = 0.0, a: float = 0.0) -> Cycle:
    ids = np.array(sorted(opp), dtype=np.int64)
    return Cycle(
        state=np.full(STATE_DIM, s / 1000.0),
        action=np.array([a, 0.0]),
        expert=np.array([1.0, 0.0]),
        s=s % L,
        opponent_ids=ids,
        opponent_s=np.array([opp[i] % L for i in ids]),
        eta_max=eta,
    )


def test_the_reward_of_an_overtake_counts_progress_gain_and_the_pass() -> None:
    st = RewardSettings()
    # 1 s: the ego covers 50 m, opponent 3 covers 40 m and goes from 5 m ahead to 5 m behind
    window = [_cycle(100.0 + 5.0 * i, {3: 105.0 + 4.0 * i}) for i in range(10)]
    ret, parts = macro_reward(window, _cycle(150.0, {3: 145.0}), L, st)
    assert parts["progress"] == pytest.approx(1.0)
    assert parts["relative"] == pytest.approx(0.5 * 10.0 / 50.0)
    assert parts["passes"] == 1.0 and parts["eta"] == 0.0
    assert ret == pytest.approx(1.0 + 0.1 + 1.0)
    # taken back the other way round, across the line s = 0 (wrapping)
    w2 = [_cycle(L - 10.0, {7: L - 12.0}, eta=1.5)] * 10
    _, p2 = macro_reward(w2, _cycle(L + 20.0, {7: L + 25.0}, eta=1.5), L, st)
    assert p2["progress"] == pytest.approx(30.0 / 50.0)
    assert p2["passes"] == -1.0 and p2["eta"] == pytest.approx(-2.0 * 0.5)


def test_an_incident_ends_the_episode_and_a_time_limit_does_not() -> None:
    cycles = [_cycle(40.0 * i, {}) for i in range(25)]
    st = RewardSettings(macro_cycles=10)
    crash = episode_transitions(cycles, True, L, st)
    clean = episode_transitions(cycles, False, L, st)
    assert crash.N == clean.N == 24
    # the last 10 transitions reach the final cycle: terminal (and penalised) after a crash
    assert crash.done.tolist() == [0.0] * 14 + [1.0] * 10 and clean.done.sum() == 0
    np.testing.assert_allclose(crash.r - clean.r, [0.0] * 14 + [st.incident] * 10)
    # a full window: 10 cycles of 40 m, 400 m at d0 = 50 m
    assert clean.r[0] == pytest.approx(400.0 / 50.0)
    np.testing.assert_array_equal(clean.s_next[0], cycles[10].state)
    np.testing.assert_array_equal(clean.a_expert, np.tile([1.0, 0.0], (24, 1)))
    with pytest.raises(ValueError, match="2 or more"):
        episode_transitions(cycles[:1], False, L)


def test_exploration_is_held_seeded_and_off_at_zero() -> None:
    w = on_line(400, v=45.0)
    base = RuleDecisionPolicy(TRACK, REF)
    quiet = ExploringPolicy(RuleDecisionPolicy(TRACK, REF), TRACK, REF, sigma=0.0)
    assert quiet.decide(w) == base.decide(w)  # the rule's decision itself
    a_e, a = quiet.last
    np.testing.assert_array_equal(a_e, a)

    def draws(seed: int) -> list[np.ndarray]:
        pol = ExploringPolicy(RuleDecisionPolicy(TRACK, REF), TRACK, REF, sigma=0.3, seed=seed)
        out = []
        for _ in range(12):
            d = pol.decide(w)
            a_e, a = pol.last
            assert d.mode == "learned"
            # the executed action is what ξ_d maps back to (l_d clipped into the track)
            np.testing.assert_allclose(action_from_decision(d, w, TRACK, REF), a, atol=1e-9)
            assert a[0] == pytest.approx(np.clip(a_e[0] + pol.noise[0], -1, 1))
            out.append(pol.noise.copy())
        return out

    first = draws(5)
    # held for 10 calls, then drawn anew; the same seed gives the same draws
    for k in range(1, 10):
        np.testing.assert_array_equal(first[k], first[0])
    assert not np.allclose(first[10], first[0])
    np.testing.assert_array_equal(np.asarray(first), np.asarray(draws(5)))


def _actor(bias: tuple[float, float]) -> MeanActor:
    """A one-layer actor that ignores the state: a = tanh(bias)."""
    return MeanActor(weights=[np.zeros((2, STATE_DIM))], biases=[np.arctanh(np.array(bias))])


def test_the_learned_policy_decides_by_its_actor_and_round_trips_its_file(tmp_path: Path) -> None:
    actor = _actor((0.5, -0.25))
    w = on_line(700, v=50.0)
    d = LearnedDecisionPolicy(TRACK, REF, actor).decide(w)
    want = decision_from_action(np.array([0.5, -0.25]), w, TRACK, REF)
    assert isinstance(d, Decision) and d == want and d.v_d == pytest.approx(0.75 * 90.0)
    save_actor(tmp_path, "bc", actor, {"steps": 3})
    again = load_actor("bc", tmp_path)
    np.testing.assert_allclose(again(np.zeros(STATE_DIM)), [0.5, -0.25])
    meta = json.loads((tmp_path / "metadata.json").read_text())
    assert meta["bc"]["steps"] == 3 and meta["bc"]["state_dim"] == STATE_DIM


def test_missing_or_foreign_policy_files_say_so(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="limitrace train policy"):
        load_actor("sac", tmp_path)
    save_actor(tmp_path, "bc", _actor((0.1, 0.1)), {})
    meta = json.loads((tmp_path / "metadata.json").read_text())
    meta["bc"]["state_format"] = "limitrace.policy_state/0"
    (tmp_path / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="policy_state/0"):
        load_actor("bc", tmp_path)
    small = MeanActor(weights=[np.zeros((2, 5))], biases=[np.zeros(2)])
    save_actor(tmp_path, "narrow", small, {})
    with pytest.raises(ValueError, match="5 state entries"):
        load_actor("narrow", tmp_path)


def test_online_exploration_holds_a_draw_of_pi_and_reports_the_mean() -> None:
    head = MeanActor(
        weights=[np.zeros((4, STATE_DIM))], biases=[np.array([0.2, -0.1, np.log(0.3), -9.0])]
    )
    w = on_line(900, v=40.0)
    pol = LearnedDecisionPolicy(TRACK, REF, head, explore=True, seed=3)
    seen = []
    for _ in range(11):
        pol.decide(w)
        mean, a = pol.last
        np.testing.assert_allclose(mean, np.tanh([0.2, -0.1]))
        seen.append(a.copy())
    assert not np.allclose(seen[0], np.tanh([0.2, -0.1]))  # a draw, not the mean
    for k in range(1, 10):
        np.testing.assert_array_equal(seen[k], seen[0])
    assert not np.allclose(seen[10], seen[0])
    # the deployed policy (no exploration) acts by the mean
    d = LearnedDecisionPolicy(TRACK, REF, head).decide(w)
    assert d == decision_from_action(np.tanh([0.2, -0.1]), w, TRACK, REF)
