"""The learned delta planner φ (S5.2) and its best-of-K update (S7.5)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from racing.planning.candidates import build_candidates, make_delta_planner
from racing.planning.decision import Decision, transition
from racing.planning.delta_net import (
    DeltaHistory,
    DeltaNet,
    DeltaNetSettings,
    LearnedDeltaPlanner,
    _torch_net,
    best_of_k_error,
    knots,
    load_delta_net,
    save_delta_net,
    spline_on_nodes,
    train_delta_net,
)
from tests.racing.planning.test_planner import ENV, LINE, REF, TRACK, on_line

SMALL = DeltaNetSettings(
    h=4, J=2, M=6, K=3, d_model=16, heads=2, layers=2, ffn=32, steps=300, batch=128
)


def _random_batch(st: DeltaNetSettings, B: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    mask = rng.random((B, st.J)) < 0.5
    mask[0] = False  # no opponent at all
    return {
        "ego": rng.standard_normal((B, 3 * st.h)),
        "opp": rng.standard_normal((B, st.J, 4 * st.h)),
        "opp_mask": mask,
        "track": rng.standard_normal((B, st.M, 7)),
    }


def _numpy_of(net: object, st: DeltaNetSettings) -> DeltaNet:
    arrays = {k: v.detach().numpy() for k, v in net.state_dict().items()}  # type: ignore[attr-defined]
    return DeltaNet(arrays, st)


def test_numpy_forward_equals_torch_with_masked_slots() -> None:
    import torch

    torch.manual_seed(3)
    net = _torch_net(SMALL).double()
    b = _random_batch(SMALL, 7, np.random.default_rng(0))
    with torch.no_grad():
        ref = net(*(torch.as_tensor(b[k]) for k in ("ego", "opp", "opp_mask", "track"))).numpy()
    out = _numpy_of(net, SMALL)(b)
    assert out.shape == (7, SMALL.K, SMALL.M)
    np.testing.assert_allclose(out, ref, atol=1e-10)
    assert np.all(np.abs(out) <= SMALL.dl_max)


def test_a_masked_opponent_slot_does_not_change_the_output() -> None:
    import torch

    torch.manual_seed(1)
    phi = _numpy_of(_torch_net(SMALL).double(), SMALL)
    b = _random_batch(SMALL, 1, np.random.default_rng(2))
    b["opp_mask"][:] = [[True, False]]
    c = {k: v.copy() for k, v in b.items()}
    c["opp"][0, 1] += 50.0  # garbage in the empty slot
    np.testing.assert_allclose(phi(b), phi(c), atol=1e-12)
    c["opp"][0, 0] += 1.0  # the seen opponent matters
    assert not np.allclose(phi(b), phi(c))


def test_spline_passes_through_the_knots_leaves_tau_ref_tangentially_and_holds() -> None:
    dl = np.array([[1.0, 2.5, 3.0, 3.0], [-0.5, -2.0, -1.0, 0.5]])
    u = knots(4)
    np.testing.assert_allclose(spline_on_nodes(dl, u), dl, atol=1e-12)
    np.testing.assert_allclose(spline_on_nodes(dl, np.array([0.0])), 0.0, atol=1e-12)
    eps = 1e-6
    start = spline_on_nodes(dl, np.array([eps]))[:, 0] / eps  # slope at u = 0
    end = spline_on_nodes(dl, np.array([1.0])) - spline_on_nodes(dl, np.array([1.0 - eps]))
    np.testing.assert_allclose(start, 0.0, atol=1e-4)
    np.testing.assert_allclose(end[:, 0] / eps, 0.0, atol=1e-4)


def test_best_of_k_error_takes_the_closest_mode_on_the_covered_knots() -> None:
    pred = np.array([[[0.0, 0.0, 0.0], [1.0, 1.0, 9.0]]])  # (1, K=2, M=3)
    target = np.array([[1.0, 1.0, 0.0]])
    # all knots: mode 0 → (1 + 1 + 0)/3, mode 1 → (0 + 0 + 81)/3
    np.testing.assert_allclose(best_of_k_error(pred, target, np.ones((1, 3))), [2.0 / 3.0])
    # the last knot not reached: mode 1 is exact
    np.testing.assert_allclose(best_of_k_error(pred, target, np.array([[1, 1, 0]])), [0.0])


def test_best_of_k_learns_both_modes_of_a_bimodal_future() -> None:
    """Half the futures go 3 m left, half 3 m right, from the same inputs: one mode (the
    regression to the mean) is off by 3 m everywhere; best-of-K puts a head on each side."""
    st = SMALL
    rng = np.random.default_rng(0)
    B = 128
    b = _random_batch(st, B, rng)
    side = np.where(rng.random(B) < 0.5, 1.0, -1.0)
    target = side[:, None] * 3.0 * knots(st.M)[None, :] ** 0.5
    mask = np.ones((B, st.M))
    net, curve = train_delta_net(b, target, mask, st)
    err = np.sqrt(best_of_k_error(net(b), target, mask).mean())
    assert err < 0.6, err
    mean_only = np.sqrt(best_of_k_error(np.zeros((B, 1, st.M)), target, mask).mean())
    assert mean_only > 2.0 and curve[-1] < curve[0]
    # seeded: the same weights again
    again, _ = train_delta_net(b, target, mask, replace(st, steps=50))
    once, _ = train_delta_net(b, target, mask, replace(st, steps=50))
    np.testing.assert_array_equal(again(b), once(b))


def test_history_tokens_wrap_the_line_and_fill_the_nearest_slots() -> None:
    st = DeltaNetSettings(h=3, J=2)
    hist = DeltaHistory(st)
    L = TRACK.L
    i = 10
    ref = transition(on_line(i), Decision(v_d=60.0, l_d=0.0, on_line=True), TRACK, REF)
    for k, s_ego in enumerate((L - 4.0, L - 2.0, L + 0.5)):  # across the line
        opp = np.array(
            [
                [s_ego + 30.0, 1.0, 50.0, 0.0],  # id 7, from the second frame on
                [s_ego - 10.0, -1.0, 55.0, 0.0],  # id 8
                [s_ego + 500.0, 0.0, 50.0, 0.0],  # id 9, out of range
            ]
        )
        opp[:, 0] %= L
        ids = np.array([7, 8, 9])
        if k == 0:
            opp, ids = opp[1:], ids[1:]
        hist.push(replace(on_line(i), ego_frenet=(s_ego % L, 0.2 * k), opponents=opp, ids=ids))
    tok = hist.tokens(ref, 200.0, TRACK)
    ego = tok.ego.reshape(3, 3)
    np.testing.assert_allclose(ego[:, 0] * 20.0, [-4.5, -2.5, 0.0], atol=1e-9)
    np.testing.assert_allclose(ego[:, 1] * 5.0, [0.0, 0.2, 0.4], atol=1e-9)
    # nearest first: id 8 (10 m behind), then id 7 (30 m ahead); id 9 beyond range
    assert tok.opp_mask.tolist() == [True, True]
    o8, o7 = tok.opp[0].reshape(3, 4), tok.opp[1].reshape(3, 4)
    np.testing.assert_allclose(o8[-1, 0] * 50.0, -10.0, atol=1e-9)
    np.testing.assert_allclose(o7[-1, 0] * 50.0, 30.0, atol=1e-9)
    assert o7[:, 3].tolist() == [0.0, 1.0, 1.0]  # id 7 was not seen in the first frame
    assert tok.track.shape == (st.M, 7)
    with pytest.raises(ValueError, match="no frame"):
        DeltaHistory(st).tokens(ref, 200.0, TRACK)


def _tiny_planner(seed: int = 0) -> LearnedDeltaPlanner:
    import torch

    torch.manual_seed(seed)
    st = DeltaNetSettings()
    return LearnedDeltaPlanner(net=_numpy_of(_torch_net(st).double(), st))


def test_learned_candidates_are_36_inside_the_track_with_hold_and_braking() -> None:
    delta = _tiny_planner()
    for i in np.linspace(0, LINE.N, 6, endpoint=False).astype(int):
        w = on_line(int(i))
        ref = transition(w, Decision(v_d=90.0, l_d=0.0, on_line=True), TRACK, REF)
        c = build_candidates(ref, delta, TRACK, ENV, float(w.x[3]), w=w)
        m = c.modes
        assert c.points.shape == (36, 30, 9) and len(set(m.names)) == 36
        assert m.names[m.hold_index] == "holdx1.00" and m.names[m.brake_index] == "hold-brake"
        assert {"L3x1.00", "R8x1.00", "M1x1.00", "M4-brake"} <= set(m.names)
        np.testing.assert_allclose(m.dl[m.hold_index], 0.0)
        q = TRACK.interp(c.s_nodes)
        half = 0.95 + 0.5
        assert np.all(c.l_nodes[:, 1:] <= q.w_left[1:] - half + 1e-9)
        assert np.all(c.l_nodes[:, 1:] >= -q.w_right[1:] + half - 1e-9)
    with pytest.raises(ValueError, match="world state"):
        build_candidates(ref, delta, TRACK, ENV, float(w.x[3]))
    # a φ with another number of modes would change K: refused
    wide = replace(DeltaNetSettings(), K=8)
    with pytest.raises(ValueError, match="make 13 lateral modes, not the 9"):
        LearnedDeltaPlanner(net=DeltaNet(delta.net.a, wide))


def test_files_round_trip_and_refuse_a_missing_or_foreign_file(tmp_path: Path) -> None:
    net = _tiny_planner().net
    save_delta_net(tmp_path, net, {"command": "test"})
    back = load_delta_net(tmp_path)
    rng = np.random.default_rng(0)
    batch = _random_batch(net.settings, 3, rng)
    np.testing.assert_array_equal(back(batch), net(batch))
    with pytest.raises(FileNotFoundError, match="limitrace train planner"):
        load_delta_net(tmp_path / "nothing")
    meta = json.loads((tmp_path / "metadata.json").read_text())
    meta["token_format"] = "limitrace.delta_tokens/0"
    (tmp_path / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="retrain"):
        load_delta_net(tmp_path)


def test_the_learned_delta_planner_is_known_by_name() -> None:
    with pytest.raises(ValueError, match="known: geometric, learned"):
        make_delta_planner("transformer")


def test_mirroring_flips_the_sides_and_is_its_own_inverse() -> None:
    from racing.planning.delta_net import mirrored

    st = SMALL
    b = _random_batch(st, 5, np.random.default_rng(4))
    y = np.random.default_rng(5).standard_normal((5, st.M))
    m, my = mirrored(b, y, st)
    np.testing.assert_allclose(my, -y)
    ego, e = b["ego"].reshape(5, st.h, 3), m["ego"].reshape(5, st.h, 3)
    np.testing.assert_allclose(e[..., 0], ego[..., 0])  # progress and speed unchanged
    np.testing.assert_allclose(e[..., 1], -ego[..., 1])  # l changes sign
    np.testing.assert_allclose(m["track"][..., 3], b["track"][..., 4])  # w_left ← w_right
    np.testing.assert_allclose(m["track"][..., 2], -b["track"][..., 2])  # κ changes sign
    back, by = mirrored(m, my, st)
    for k in b:
        np.testing.assert_allclose(back[k], b[k])
    np.testing.assert_allclose(by, y)
