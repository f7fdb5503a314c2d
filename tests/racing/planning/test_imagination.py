"""D_wm (S7.3): imagined episodes step 1 s at a time along the world model's own futures."""

from __future__ import annotations

import numpy as np
import pytest

from racing.planning.imagination import ImaginationSettings, imagine_episode
from racing.planning.learned import RewardSettings, episode_transitions
from racing.planning.policy_state import STATE_DIM
from tests.racing.planning.test_planner import ENV, REF, TRACK, WM


@pytest.mark.parametrize("seed", [3, 11])
def test_an_imagined_episode_advances_by_the_models_prediction(seed: int) -> None:
    st = ImaginationSettings(steps=4)
    ep = imagine_episode(seed, TRACK, REF, WM, ENV, sigma=0.2, settings=st)
    assert ep.outcome in ("success", "collision", "boundary", "instability")
    assert 2 <= len(ep.cycles) <= st.steps + 1
    if ep.outcome == "success":
        assert len(ep.cycles) == st.steps + 1
    for a, b in zip(ep.cycles, ep.cycles[1:], strict=False):
        assert a.state.shape == (STATE_DIM,) and np.all(np.isfinite(b.state))
        # one second at the speeds of either end (v_x / 50 is the state's first entry)
        ds = (b.s - a.s) % TRACK.L
        v_lo, v_hi = sorted((50.0 * a.state[0], 50.0 * b.state[0]))
        assert 0.8 * v_lo - 1.0 <= ds <= 1.2 * v_hi + 1.0
        np.testing.assert_array_equal(a.opponent_ids, b.opponent_ids)
    tr = episode_transitions(
        ep.cycles, ep.outcome != "success", TRACK.L, RewardSettings(macro_cycles=1)
    )
    assert tr.s.shape[0] == len(ep.cycles) - 1
    assert tr.done.sum() == (0 if ep.outcome == "success" else 1)


def test_the_variations_reach_past_the_benchmarks_ranges() -> None:
    sc = ImaginationSettings().scenarios()
    assert sc.ego_speed_frac[1] > 1.0 and sc.mu_range[0] < 0.9 and sc.ds_range[1] > 80.0
