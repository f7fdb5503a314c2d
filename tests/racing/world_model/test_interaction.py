"""Interaction prediction (S4.2): the CV baseline, the rollout's invariances, torch == numpy,
training (S7.2, eq. supp_s7_update_int) on synthetic data and persistence."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from racing.track import load_track
from racing.world_model.dataset import RecordedEpisode, world_accelerations
from racing.world_model.interaction import (
    InteractionKernel,
    InteractionModel,
    InteractionSettings,
    TrackContext,
    constant_velocity,
    evaluate,
    load,
    save,
    track_context,
    train_interaction,
    windows,
)

torch.set_num_threads(1)

SETTINGS = InteractionSettings(hidden=16, latent=4, epochs=1, batch=64)
CTX = track_context(load_track("yas_north"), SETTINGS)
L = CTX.length
H = 30
DT = 0.1


def _scene(b: int = 5, j: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random but plausible ego futures (B, H+1, 4), opponents (B, J, 4), present (B, J)."""
    rng = np.random.default_rng(seed)
    s0 = rng.uniform(0.0, L, b)
    v = rng.uniform(30.0, 60.0, b)
    t = np.arange(H + 1) * DT
    ego = np.zeros((b, H + 1, 4))
    ego[..., 0] = np.mod(s0[:, None] + v[:, None] * t, L)
    ego[..., 1] = rng.normal(0.0, 1.0, (b, 1)) + 0.5 * np.sin(t)
    ego[..., 2] = v[:, None] + 2.0 * t
    ego[..., 3] = 0.5 * np.cos(t)
    opp = np.stack(
        [
            np.mod(s0[:, None] + rng.uniform(-80.0, 80.0, (b, j)), L),
            rng.uniform(-4.0, 4.0, (b, j)),
            rng.uniform(30.0, 60.0, (b, j)),
            rng.normal(0.0, 0.5, (b, j)),
        ],
        -1,
    )
    present = rng.random((b, j)) > 0.3
    return ego, opp, present


def _perturbed(settings: InteractionSettings = SETTINGS, scale: float = 0.3) -> InteractionModel:
    """A model whose weights are random everywhere (the untrained one is exactly CV)."""
    model = InteractionModel(settings)
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(scale * torch.randn(p.shape, generator=gen))
    return model.double()


def _torch_rollout(model: InteractionModel, ego, opp, present) -> np.ndarray:  # type: ignore[no-untyped-def]
    with torch.no_grad():
        out = model.rollout(
            torch.as_tensor(ego), torch.as_tensor(opp), torch.as_tensor(present), CTX
        )
    return out.numpy()


# ---------------------------------------------------------------------- baseline


def test_constant_velocity_hand_computed() -> None:
    opp = np.array([[[100.0, 1.0, 50.0, -0.5], [L - 2.0, -2.0, 30.0, 0.0]]])
    cv = constant_velocity(opp, H=3, dt=0.1, track_length=L)
    assert cv.shape == (1, 2, 4, 4)
    np.testing.assert_allclose(cv[0, 0, :, 0], [100.0, 105.0, 110.0, 115.0])
    np.testing.assert_allclose(cv[0, 0, :, 1], [1.0, 0.95, 0.9, 0.85])
    np.testing.assert_allclose(cv[0, 0, :, 2:], [[50.0, -0.5]] * 4)
    # across the start/finish line s wraps to [0, L)
    np.testing.assert_allclose(cv[0, 1, :, 0], [L - 2.0, 1.0, 4.0, 7.0], atol=1e-9)
    # without L it keeps counting
    assert constant_velocity(opp, 3, 0.1)[0, 1, -1, 0] == pytest.approx(L + 7.0)


def _context_free(model: InteractionModel) -> InteractionModel:
    """Switch off every path of the track context (v_p, κ, widths), so that the model
    depends on s only through the gaps to the ego: shifting the scene along the track
    shifts the output."""
    with torch.no_grad():
        model.p["tr__Wctx"].zero_()
        model.p["enc_o__W1"][6:].zero_()  # v_p, κ, width and pace features at t
        model.p["tr__Wc"][1].zero_()  # the pace intention ρ
        model.p["gains"][0] = 0.0  # k_v ρ v_p(s)
        model.p["gains"][3] = 0.0  # g_κ κ l v_s
    return model


def test_relative_gap_wraps_at_the_start_line() -> None:
    """Ego 1 m before the line, an opponent 4 m past it: 5 m ahead, not L − 5 behind. The
    (context-free) model predicts exactly what it predicts for the same scene mid-lap."""
    k = _context_free(_perturbed()).kernel(CTX)
    ego, opp, present = _scene(b=1, j=2)
    present[:] = True
    ego[..., 0] = np.mod(L - 1.0 + 40.0 * np.arange(H + 1) * DT, L)
    opp[0, :, 0] = [4.0, L - 30.0]  # 5 m ahead, 29 m behind
    at_line = k.rollout(ego, opp, present, L)
    shift = 1000.0
    ego_mid, opp_mid = ego.copy(), opp.copy()
    ego_mid[..., 0] = np.mod(ego[..., 0] + shift, L)
    opp_mid[..., 0] = np.mod(opp[..., 0] + shift, L)
    mid_lap = k.rollout(ego_mid, opp_mid, present, L)
    np.testing.assert_allclose(mid_lap[..., 1:], at_line[..., 1:], atol=1e-9)
    np.testing.assert_allclose(np.mod(at_line[..., 0] + shift, L), mid_lap[..., 0], atol=1e-7)
    # while an opponent at L − 5 seen from the ego at 0 (no wrap handling) would differ
    gap = np.mod(at_line[0, 0, 0, 0] - ego[0, 0, 0] + L / 2, L) - L / 2
    assert gap == pytest.approx(5.0)


def test_untrained_model_is_constant_velocity() -> None:
    model = InteractionModel(SETTINGS)
    ego, opp, present = _scene()
    cv = constant_velocity(opp, H, DT, L)
    np.testing.assert_allclose(model.kernel(CTX).rollout(ego, opp, present, L), cv, atol=1e-9)
    out = model.rollout(
        torch.as_tensor(ego), torch.as_tensor(opp), torch.as_tensor(present), CTX
    ).detach()
    np.testing.assert_allclose(out.numpy(), cv, atol=1e-2)  # float32 parameters


# ---------------------------------------------------------------------- rollout properties


def test_output_shape_and_index_zero_is_the_input() -> None:
    ego, opp, present = _scene()
    out = _perturbed().kernel(CTX).rollout(ego, opp, present, L)
    assert out.shape == (5, 4, H + 1, 4)
    np.testing.assert_allclose(out[:, :, 0], opp, atol=1e-9)
    assert np.all((out[..., 0] >= 0.0) & (out[..., 0] < L))
    assert np.all(np.isfinite(out))


def test_absent_opponents_do_not_change_present_ones() -> None:
    k = _perturbed().kernel(CTX)
    ego, opp, present = _scene()
    present[:, 2] = False
    a = k.rollout(ego, opp, present, L)
    opp2 = opp.copy()
    opp2[:, 2] = [17.0, -3.0, 5.0, 2.0]  # anything in the absent slot
    b = k.rollout(ego, opp2, present, L)
    np.testing.assert_allclose(a[:, [0, 1, 3]], b[:, [0, 1, 3]], atol=1e-12)
    # dropping the slot altogether gives the same predictions too
    c = k.rollout(ego, opp[:, [0, 1, 3]], present[:, [0, 1, 3]], L)
    np.testing.assert_allclose(a[:, [0, 1, 3]], c, atol=1e-12)
    # and the absent one is extrapolated at constant velocity
    np.testing.assert_allclose(b[:, 2], constant_velocity(opp2, H, DT, L)[:, 2], atol=1e-9)


def test_permuting_slots_permutes_the_output() -> None:
    k = _perturbed().kernel(CTX)
    ego, opp, present = _scene()
    perm = [2, 0, 3, 1]
    a = k.rollout(ego, opp, present, L)
    b = k.rollout(ego, opp[:, perm], present[:, perm], L)
    np.testing.assert_allclose(a[:, perm], b, atol=1e-12)


def test_model_reacts_to_the_ego_and_other_opponents() -> None:
    k = _perturbed().kernel(CTX)
    ego, opp, present = _scene()
    present[:] = True
    a = k.rollout(ego, opp, present, L)
    ego2 = ego.copy()
    ego2[:, 10:, 1] += 2.0  # the ego's candidate changes lane from step 10
    assert np.abs(k.rollout(ego2, opp, present, L)[:, :, 12:] - a[:, :, 12:]).max() > 1e-6
    present2 = present.copy()
    present2[:, 3] = False
    assert np.abs(k.rollout(ego, opp, present2, L)[:, :3] - a[:, :3]).max() > 1e-6


def test_kernel_equals_torch_rollout() -> None:
    model = _perturbed()
    for j in (0, 1, 4):
        ego, opp, present = _scene(b=7, j=j, seed=j)
        a = model.kernel(CTX).rollout(ego, opp, present, L)
        b = _torch_rollout(model, ego, opp, present)
        assert a.shape == b.shape == (7, j, H + 1, 4)
        np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-9)


def test_kernel_equals_torch_rollout_with_observed_accelerations() -> None:
    model = _perturbed()
    ego, opp, present = _scene(b=6, j=3, seed=5)
    accel = np.random.default_rng(5).uniform(-20.0, 8.0, (6, 3))
    a = model.kernel(CTX).rollout(ego, opp, present, L, accel)
    with torch.no_grad():
        b = model.rollout(
            *(torch.as_tensor(x) for x in (ego, opp, present)), CTX, torch.as_tensor(accel)
        ).numpy()
    np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-9)
    zero = model.kernel(CTX).rollout(ego, opp, present, L, np.zeros((6, 3)))
    np.testing.assert_array_equal(zero, model.kernel(CTX).rollout(ego, opp, present, L))
    assert not np.allclose(a, zero)  # the history is an input


def test_a_car_still_speeding_up_is_predicted_further_ahead() -> None:
    """With only the pace term on (a_s = k_v (ρ v_p(s) − v_s), ρ = (v_s + τ a_obs) / v_p at
    t), an opponent observed accelerating is predicted faster and further than the same
    opponent at a steady speed; braking, slower."""
    model = InteractionModel(SETTINGS).double()
    with torch.no_grad():
        model.p["int__W3"].zero_()
        model.p["int__b3"].zero_()
        model.p["gains"][0] = 2.0 / 5.0  # k_v = 2 /s
        model.p["pace_tau"][0] = 0.5  # τ = 0.5 s
    k = model.kernel(CTX)
    ego, opp, present = _scene(b=1, j=1, seed=2)
    present[:] = True
    out = {a: k.rollout(ego, opp, present, L, np.array([[a]]))[0, 0, -1] for a in (-8.0, 0.0, 6.0)}
    assert out[6.0][2] > out[0.0][2] > out[-8.0][2]  # v_s at t + H
    ahead = np.mod(out[6.0][0] - out[0.0][0], L)
    assert 0.0 < ahead < 0.5 * L


def test_no_opponents_and_a_short_horizon() -> None:
    k = InteractionModel(SETTINGS).kernel(CTX)
    ego, opp, present = _scene(b=3, j=0)
    assert k.rollout(ego, opp, present, L).shape == (3, 0, H + 1, 4)
    ego, opp, present = _scene(b=2, j=2)
    assert k.rollout(ego[:, :6], opp, present, L).shape == (2, 2, 6, 4)


@pytest.mark.parametrize(
    ("ego_shape", "opp_shape", "present_shape", "length", "match"),
    [
        ((2, 31), (2, 4, 4), (2, 4), L, "ego_future must be"),
        ((2, 1, 4), (2, 4, 4), (2, 4), L, "ego_future must be"),
        ((2, 31, 4), (3, 4, 4), (3, 4), L, "opponents must be"),
        ((2, 31, 4), (2, 4, 3), (2, 4), L, "opponents must be"),
        ((2, 31, 4), (2, 5, 4), (2, 5), L, "at most 4 opponents"),
        ((2, 31, 4), (2, 4, 4), (2, 3), L, "present must be"),
        ((2, 31, 4), (2, 4, 4), (2, 4), L, "accel must be"),
        ((2, 31, 4), (2, 4, 4), (2, 4), 0.0, "track_length must be"),
        ((2, 31, 4), (2, 4, 4), (2, 4), 1000.0, "does not match the kernel's circuit"),
    ],
)
def test_bad_inputs_raise(ego_shape, opp_shape, present_shape, length, match) -> None:  # type: ignore[no-untyped-def]
    model = InteractionModel(SETTINGS)
    args = (np.zeros(ego_shape), np.zeros(opp_shape), np.ones(present_shape, bool), length)
    accel = np.zeros((2, 3)) if match == "accel must be" else None
    with pytest.raises(ValueError, match=match):
        model.kernel(CTX).rollout(*args, accel)
    if length == L:  # (the torch model takes the context itself, and with it L)
        with pytest.raises(ValueError, match=match):
            model.rollout(
                *(torch.as_tensor(a) for a in args[:3]),
                CTX,
                None if accel is None else torch.as_tensor(accel),
            )


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="hidden"):
        InteractionSettings(hidden=0)
    with pytest.raises(ValueError, match="dt"):
        InteractionSettings(dt=-0.1)
    with pytest.raises(ValueError, match="unknown InteractionSettings keys"):
        InteractionSettings.from_json('{"hiden": 3}')
    st = InteractionSettings(hidden=8, seed=3)
    assert InteractionSettings.from_json(st.to_json()) == st


# ---------------------------------------------------------------------- training


def _synthetic_episodes(n: int, rows: int = 45, seed: int = 0) -> list[RecordedEpisode]:
    """Opponents that converge to a lateral offset (critically damped, ω = 1.2 rad/s) and a
    target speed ``pace × v_p(s)`` (first order, τ = 0.5 s), the context's speed profile,
    while the ego drives the centerline at its own pace."""
    length = CTX.length
    v_p = CTX.table[:, 0]
    cell = len(v_p) / length

    def profile(s: np.ndarray) -> np.ndarray:
        return v_p[np.minimum((np.mod(s, length) * cell).astype(int), len(v_p) - 1)]

    rng = np.random.default_rng(seed)
    out = []
    sub = 10  # integration sub-steps per 0.1 s row
    h = DT / sub
    for i in range(n):
        world = np.zeros((rows, 5, 5))
        j_n = int(rng.integers(1, 5))
        s = rng.uniform(0.0, length) + np.concatenate([[0.0], rng.uniform(-60.0, 60.0, j_n)])
        pace = rng.uniform(0.75, 0.95, j_n + 1)
        v = pace * profile(s) * rng.uniform(0.9, 1.1, j_n + 1)
        lat = np.concatenate([[0.0], rng.uniform(-3.0, 3.0, j_n)])
        l_ref = np.concatenate([[0.0], rng.uniform(-3.0, 3.0, j_n)])
        ld = np.zeros(j_n + 1)
        for t in range(rows):
            world[t, : j_n + 1] = np.column_stack((np.mod(s, length), lat, v, ld, np.ones(j_n + 1)))
            for _ in range(sub):
                ld = ld + (1.44 * (l_ref - lat) - 2.4 * ld) * h
                v = v + (pace * profile(s) - v) / 0.5 * h
                s, lat = s + v * h, lat + ld * h
        meta = {"track": "yas_north", "seed": i}
        path = Path(f"synthetic_{i}.npz")
        out.append(RecordedEpisode(path, np.zeros((0, 14)), world, np.zeros((rows, 2)), meta))
    return out


def test_windows_stay_inside_episodes() -> None:
    eps = _synthetic_episodes(3, rows=35)
    w = windows(eps, H)
    assert len(w) == 3 * (35 - H)
    assert w.ego_future.shape == (len(w), H + 1, 4)
    assert w.target.shape == (len(w), 4, H + 1, 4)
    np.testing.assert_array_equal(w.target[:, :, 0], w.opponents)
    np.testing.assert_array_equal(w.ego_future[0], eps[0].world[: H + 1, 0, :4])
    # each window's a_obs is its opponents' history at its first row
    np.testing.assert_array_equal(
        w.accel[: 35 - H], world_accelerations(eps[0].world)[: 35 - H, 1:]
    )
    assert windows(_synthetic_episodes(2, rows=40), H).relevant.any()
    with pytest.raises(ValueError, match="31 rows"):
        windows(_synthetic_episodes(1, rows=20), H)


def test_gradients_reach_every_parameter() -> None:
    eps = _synthetic_episodes(4)
    model = InteractionModel(SETTINGS)
    train_interaction(model, eps, dataclasses.replace(SETTINGS, epochs=1, batch=8))
    w = windows(eps, H)
    model.zero_grad()  # (not the training's last gradients)
    pred = model.rollout(
        torch.as_tensor(w.ego_future, dtype=torch.float32),
        torch.as_tensor(w.opponents, dtype=torch.float32),
        torch.as_tensor(w.present),
        CTX,
        torch.as_tensor(w.accel, dtype=torch.float32),
    )
    loss = pred[..., 1:, :2] - torch.as_tensor(w.target[..., 1:, :2], dtype=torch.float32)
    loss = (loss.square() * torch.as_tensor(w.relevant)[..., None, None]).mean()
    loss.backward()  # type: ignore[no-untyped-call]
    for name, p in model.p.items():
        assert p.grad is not None and float(p.grad.abs().max()) > 0.0, name


def test_training_on_synthetic_data_beats_constant_velocity() -> None:
    st = dataclasses.replace(SETTINGS, epochs=15, batch=32, lr=5e-3)
    model = InteractionModel(st)
    losses: list[float] = []
    report = train_interaction(
        model, _synthetic_episodes(30), st, progress=lambda e, v: losses.append(v)
    )
    assert report.epoch_losses == losses and len(losses) == 15
    assert losses[-1] < 0.8 * losses[0]
    m = evaluate(model, _synthetic_episodes(10, seed=99))
    assert m.n_samples > 0 and m.horizon_s == pytest.approx(3.0)
    assert m.ade_mean_m < 0.6 * m.ade_cv_mean_m
    assert m.fde_mean_m < 0.6 * m.fde_cv_mean_m
    assert math.isfinite(report.metadata["final_loss_m"])


# ---------------------------------------------------------------------- persistence


def test_save_load_round_trip(tmp_path: Path) -> None:
    model = _perturbed().float()
    path = tmp_path / "interaction.pt"
    save(model, path, {"data_hash": "abc"})
    loaded, meta = load(path)
    assert meta == {"data_hash": "abc"}
    assert loaded.settings == model.settings
    ego, opp, present = _scene()
    np.testing.assert_array_equal(
        loaded.kernel(CTX).rollout(ego, opp, present, L),
        model.kernel(CTX).rollout(ego, opp, present, L),
    )
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not an interaction model"):
        load(tmp_path / "other.pt")


def test_compiled_transition_equals_numpy() -> None:
    """The compiled recursive transition (``_jit``) is the numpy one to round-off, absent
    opponents, car following and a NaN input included."""
    k = _perturbed().kernel(CTX)
    for j, seed in ((1, 3), (4, 4)):
        ego, opp, present = _scene(b=6, j=j, seed=seed)
        opp[0, :, 0] = ego[0, 0, 0] + 10.0 * np.arange(1, j + 1)  # a queue ahead of the ego
        opp[0, :, 1] = ego[0, 0, 1]
        k.compiled = True
        a = k.rollout(ego, opp, present, L)
        k.compiled = False
        b = k.rollout(ego, opp, present, L)
        np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-9)
    opp[1, 0, 2] = np.nan
    k.compiled = True
    a = k.rollout(ego, opp, present, L)
    k.compiled = False
    with np.errstate(invalid="ignore"):
        b = k.rollout(ego, opp, present, L)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(a[2:], b[2:], rtol=0.0, atol=1e-9)


# ---------------------------------------------------------------------- circuits


def test_track_context_is_the_circuit_in_use() -> None:
    """κ and the widths are the track's own; v_p respects the profile's bounds; a model's
    weights run on any circuit's context, and the context changes the prediction."""
    monza = load_track("monza")
    ctx = track_context(monza, SETTINGS)
    assert ctx.name == monza.name and ctx.length == pytest.approx(monza.L)
    assert ctx.table.shape == (monza.N, 4)
    np.testing.assert_array_equal(ctx.table[:, 1], monza.kappa)
    np.testing.assert_array_equal(ctx.table[:, 2:], np.column_stack([monza.w_left, monza.w_right]))
    v_p = ctx.table[:, 0]
    assert v_p.max() <= SETTINGS.profile_v_max + 1e-9 and v_p.min() > 10.0
    with pytest.raises(ValueError, match=r"\(G ≥ 3, 4\)"):
        dataclasses.replace(ctx, table=ctx.table[:, :2])

    model = _perturbed()
    on_monza = model.kernel(ctx)
    assert isinstance(on_monza, InteractionKernel) and on_monza.track_length == ctx.length
    ego, opp, present = _scene(b=3, j=2, seed=5)
    ego[..., 0] = np.mod(ego[..., 0], ctx.length)
    opp[..., 0] = np.mod(opp[..., 0], ctx.length)
    a = on_monza.rollout(ego, opp, present, ctx.length)
    with torch.no_grad():
        b = model.rollout(*(torch.as_tensor(x) for x in (ego, opp, present)), ctx).numpy()
    np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-9)  # numpy == torch on any circuit
    np.testing.assert_array_equal(
        model.kernel(CTX).on(ctx).rollout(ego, opp, present, ctx.length), a
    )
    # the same scene read on a context whose bends and widths differ predicts differently
    flat = TrackContext(
        "flat",
        ctx.length,
        np.tile([60.0, 0.0, 6.0, 6.0], (monza.N, 1)),
    )
    assert np.abs(on_monza.on(flat).rollout(ego, opp, present, ctx.length) - a).max() > 1e-3
    with pytest.raises(ValueError, match="kernel's circuit 'yas_north'"):
        model.kernel(CTX).rollout(ego, opp, present, ctx.length)


def test_training_batches_each_circuit_on_its_own_context() -> None:
    """Episodes of two circuits: each window keeps its circuit, and training and
    evaluation run each on its own context (a window rolled out on the other circuit's
    length would raise)."""
    eps = _synthetic_episodes(3)
    other = [
        RecordedEpisode(
            e.path.with_name(f"monza_{i}.npz"),
            e.ego,
            e.world,
            e.action,
            {**e.meta, "track": "monza"},
        )
        for i, e in enumerate(_synthetic_episodes(3, seed=1))
    ]
    w = windows(eps + other, H)
    assert set(w.track.tolist()) == {"yas_north", "monza"}
    assert np.all(w.track_length[w.track == "monza"] == pytest.approx(load_track("monza").L))
    model = InteractionModel(SETTINGS)
    report = train_interaction(model, eps + other, dataclasses.replace(SETTINGS, batch=16))
    assert math.isfinite(report.epoch_losses[-1]) and "track" not in report.metadata["settings"]
    m = evaluate(model, eps + other)
    assert m.n_samples == int(w.relevant.sum())
