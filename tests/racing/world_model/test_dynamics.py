"""Tests of the learned ego-dynamics model (S4.1, eq. supp_wm_dyn; S7, eq. supp_s7_update_dyn)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from racing.vehicle import single_track as cd
from racing.world_model.dynamics import (
    BackboneParams,
    DynamicsSettings,
    EgoDynamicsModel,
    SingleTrackTorch,
    evaluate_rmse,
    load,
    save,
    train_dynamics,
)

torch.set_num_threads(1)

P0 = cd.SingleTrackParams.from_vehicle()
DT = 0.05
SUBSTEPS = 4
H = 4  # [steps] history of the residual in these tests


def _model(**changes: object) -> EgoDynamicsModel:
    settings = dataclasses.replace(DynamicsSettings(dt=DT, substeps=SUBSTEPS, h=H), **changes)
    return EgoDynamicsModel(settings, P0)


def _random_xu(
    rng: np.random.Generator, n: int, vx: tuple[float, float] = (-2.0, 70.0)
) -> tuple[np.ndarray, np.ndarray]:
    x = np.column_stack(
        (
            rng.uniform(-100, 100, n),
            rng.uniform(-100, 100, n),
            rng.uniform(-math.pi, math.pi, n),
            rng.uniform(*vx, n),  # default range includes the v̄_x floor
            rng.uniform(-2.0, 2.0, n),
            rng.uniform(-1.0, 1.0, n),
        )
    )
    u = np.column_stack((rng.uniform(-15, 10, n), rng.uniform(-0.2, 0.2, n)))
    return x, u


def _trajectories(
    p: cd.SingleTrackParams, n: int, T: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """States (n, T, 6) and controls (n, T, 2) of the numpy single-track model under
    multi-sine steering and acceleration, 20–45 m/s."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    X = np.empty((n, T, 6))
    U = np.empty((n, T, 2))
    for i in range(n):
        f = rng.uniform(0.2, 1.5, 3)
        ph = rng.uniform(0, 2 * math.pi, 3)
        delta = 0.04 * np.sin(2 * math.pi * f[0] * t + ph[0]) + 0.02 * np.sin(
            2 * math.pi * f[1] * t + ph[1]
        )
        a_x = 3.0 * np.sin(2 * math.pi * f[2] * t + ph[2])
        U[i] = np.column_stack((a_x, delta))
        X[i, 0] = [0.0, 0.0, rng.uniform(-3, 3), rng.uniform(25, 40), 0.0, 0.0]
        for k in range(T - 1):
            X[i, k + 1] = cd.step(X[i, k], U[i, k], p, DT, substeps=SUBSTEPS)
    return X, U


def test_backbone_equals_numpy_f_c_and_step() -> None:
    rng = np.random.default_rng(1)
    bb = SingleTrackTorch(P0, DynamicsSettings(substeps=SUBSTEPS, tire="linear"))
    x, u = _random_xu(rng, 400)  # f_c over the whole speed range, v̄_x floor included
    with torch.no_grad():
        xdot = bb.f_c(torch.from_numpy(x), torch.from_numpy(u)).numpy()
    np.testing.assert_allclose(xdot, cd.f_c(x, u, P0), rtol=1e-10, atol=1e-9)
    # step where explicit Euler is stable (below ~15 m/s it amplifies round-off by design)
    x, u = _random_xu(rng, 400, vx=(15.0, 70.0))
    with torch.no_grad():
        got = bb(torch.from_numpy(x), torch.from_numpy(u), DT).numpy()
    np.testing.assert_allclose(got, cd.step(x, u, P0, DT, substeps=SUBSTEPS), rtol=1e-9, atol=1e-9)
    p = bb.params()
    assert (p.C_f, p.C_r, p.I_z, p.k_ax, p.c_x, p.k_f, p.k_r) == pytest.approx(
        (P0.C_f, P0.C_r, P0.I_z, 1.0, 0.0, 0.0, 0.0), rel=1e-12, abs=1e-15
    )


def test_untrained_residual_model_is_backbone() -> None:
    rng = np.random.default_rng(2)
    model = _model()
    h = model.h
    xh = torch.from_numpy(np.stack([_random_xu(rng, h, vx=(20, 60))[0] for _ in range(8)]))
    uh = torch.from_numpy(np.stack([_random_xu(rng, h)[1] for _ in range(8)]))  # (8, h, 2)
    uF = torch.from_numpy(np.stack([_random_xu(rng, 6)[1] for _ in range(8)]))  # (8, 6, 2)
    with torch.no_grad():
        full = model.rollout(xh, uh, uF, DT)
        model.use_residual = False
        bare = model.rollout(xh, uh, uF, DT)
    assert torch.equal(full, bare)


def _ranges(s: DynamicsSettings) -> dict[str, tuple[float, float]]:
    """Physical bounds of every learnable θ_dyn entry."""
    out = {
        name: (getattr(s, f"{name}_range")[0] * nom, getattr(s, f"{name}_range")[1] * nom)
        for name, nom in (("C_f", P0.C_f), ("C_r", P0.C_r), ("I_z", P0.I_z))
    }
    for name in ("mu", "k_ax", "c_x", "tau_delta", "delta_rate", "tau_ax", "delay"):
        out[name] = getattr(s, f"{name}_range")
    out["k_f"] = out["k_r"] = s.aero_range
    return out


def _assert_in_bounds(s: DynamicsSettings, p: BackboneParams) -> None:
    for name, (lo, hi) in _ranges(s).items():
        value = getattr(p, name)
        assert math.isfinite(value) and lo <= value <= hi, name


@pytest.mark.parametrize("raw", [-1e6, 1e6])
def test_parameters_bounded_for_extreme_raw(raw: float) -> None:
    s = DynamicsSettings()
    bb = SingleTrackTorch(P0, s)
    with torch.no_grad():
        for q in bb.parameters():
            q.fill_(raw)
    _assert_in_bounds(s, bb.params())


def test_parameters_bounded_after_huge_steps() -> None:
    s = DynamicsSettings(substeps=SUBSTEPS, dt=DT, h=H)
    model = EgoDynamicsModel(s, P0)
    opt = torch.optim.SGD(model.backbone.parameters(), lr=1e8)
    X, U = _trajectories(P0, 4, 12, seed=3)
    xh, uh, uF = torch.from_numpy(X[:, :4]), torch.from_numpy(U[:, :4]), torch.from_numpy(U[:, 4:])
    for sign in (1.0, -1.0, 1.0):
        opt.zero_grad()
        (sign * model.rollout(xh, uh, uF, DT)[..., 3:].sum()).backward()
        opt.step()
        _assert_in_bounds(s, model.params())


def test_gradients_reach_backbone_and_residual() -> None:
    model = _model(tire="saturating")
    X, U = _trajectories(P0, 2, 12, seed=4)
    U[:, 3:, 1] += 0.08  # a steering step beyond the rate limit inside the history
    xh = torch.from_numpy(X[:, 1:5])
    uh = torch.from_numpy(U[:, :4])
    uF = torch.from_numpy(U[:, 4:8])
    # a non-zero last layer so the gradient reaches the hidden layers too
    with torch.no_grad():
        last = model.residual.mlp[-1]
        assert isinstance(last, torch.nn.Linear)
        last.weight.normal_(0.0, 0.1)
    (model.rollout(xh, uh, uF, DT)[..., 3:] ** 2).sum().backward()
    for name, q in model.named_parameters():
        assert q.grad is not None and torch.any(q.grad != 0), name


def test_rollout_shape_and_causality() -> None:
    model = _model()
    with torch.no_grad():
        for m in model.residual.modules():
            if isinstance(m, torch.nn.Linear):
                m.weight.normal_(0.0, 0.2)
    X, U = _trajectories(P0, 3, 20, seed=5)
    xh, uh = torch.from_numpy(X[:, 2:6]), torch.from_numpy(U[:, 1:5])
    uF = torch.from_numpy(U[:, 5:12]).clone()
    with torch.no_grad():
        P = model.rollout(xh, uh, uF, DT)
        assert P.shape == (3, 7, 6)
        k = 3
        uF2 = uF.clone()
        uF2[:, k] += torch.tensor([2.0, 0.05], dtype=uF.dtype)
        P2 = model.rollout(xh, uh, uF2, DT)
    assert torch.equal(P[:, :k], P2[:, :k])
    assert not torch.allclose(P[:, k], P2[:, k])


def test_identifies_perturbed_rear_stiffness() -> None:
    true = dataclasses.replace(P0, C_r=0.8 * P0.C_r)
    X, U = _trajectories(true, 6, 80, seed=6)
    model = _model(
        use_residual=False,
        tire="linear",
        actuator="none",
        aero_range=(-1e-12, 1e-12),  # no load growth: C(v) would trade off against C
        epochs=15,
        batch_size=64,
        eval_horizon=10,
    )
    report = train_dynamics(model, list(zip(X, U, strict=True)))
    assert report.params.C_r == pytest.approx(true.C_r, rel=0.1)
    assert report.params.C_f == pytest.approx(true.C_f, rel=0.1)
    assert report.params.I_z == pytest.approx(true.I_z, rel=0.1)
    for channel in ("vx", "vy", "r", "a_x", "a_y"):
        assert getattr(report.rmse_after, channel) < 0.5 * getattr(report.rmse_before, channel)
    assert report.epoch_losses[-1] < report.epoch_losses[0]


def test_training_with_residual_is_deterministic_and_improves() -> None:
    true = dataclasses.replace(P0, C_r=0.8 * P0.C_r)
    X, U = _trajectories(true, 3, 40, seed=7)
    episodes = list(zip(X, U, strict=True))
    reports = [train_dynamics(_model(epochs=4, batch_size=32), episodes) for _ in range(2)]
    assert reports[0].epoch_losses == reports[1].epoch_losses
    assert reports[0].params == reports[1].params
    assert reports[0].rmse_after.vy < reports[0].rmse_before.vy


def test_save_load_round_trip(tmp_path: Path) -> None:
    model = _model(tire="saturating")
    with torch.no_grad():
        model.backbone.C_r.raw.add_(0.3)
        for m in model.residual.modules():
            if isinstance(m, torch.nn.Linear):
                m.weight.normal_(0.0, 0.2)
    X, U = _trajectories(P0, 2, 30, seed=8)
    path = tmp_path / "ego.pt"
    save(model, path, {"track": "test", "laps": 3})
    loaded = load(path)
    assert loaded.metadata == {"track": "test", "laps": 3}
    assert loaded.model.settings == model.settings
    assert loaded.model.params() == model.params()
    episodes = list(zip(X, U, strict=True))
    assert evaluate_rmse(loaded.model, episodes) == evaluate_rmse(model, episodes)
    assert loaded.model.aero == model.aero
    with pytest.raises(TypeError):
        save(model, tmp_path / "bad.pt", {"x": object()})


def test_kernel_reproduces_rollout() -> None:
    rng = np.random.default_rng(9)
    torch.manual_seed(9)  # the models' initial weights
    gen = torch.Generator().manual_seed(9)
    for settings in (
        DynamicsSettings(),  # plant nominal, saturating tire, lag actuator, residual
        DynamicsSettings(tire="linear", actuator="none", h=3),
        DynamicsSettings(use_residual=False),
    ):
        model = EgoDynamicsModel(settings)
        with torch.no_grad():
            for q in model.parameters():
                # non-zero residual, off-nominal θ_dyn
                q.add_(0.1 * torch.randn(q.shape, generator=gen, dtype=q.dtype))
        B, h = 5, settings.h
        xh = np.stack([_random_xu(rng, h, vx=(20.0, 60.0))[0] for _ in range(B)])
        uh = np.stack([_random_xu(rng, h)[1] for _ in range(B)])
        uF = np.stack([_random_xu(rng, 30)[1] for _ in range(B)])
        with torch.no_grad():
            want = model.rollout(*(torch.from_numpy(a) for a in (xh, uh, uF)), settings.dt)
        kernel = model.kernel()
        assert (kernel.dt, kernel.h) == (settings.dt, h)
        assert kernel.params() == model.params()
        carry = kernel.start(xh, uh)
        got = []
        for k in range(30):
            carry, x = kernel.step(carry, uF[:, k])
            got.append(x)
        np.testing.assert_allclose(np.stack(got, axis=1), want.numpy(), rtol=0, atol=1e-9)


def test_actuator_lag_delays_but_keeps_the_steady_state() -> None:
    x0 = np.array([0.0, 0.0, 0.0, 30.0, 0.0, 0.0])
    xh = torch.from_numpy(np.tile(x0, (1, 4, 1)))
    uh = torch.zeros((1, 4, 2), dtype=torch.float64)
    uF = torch.zeros((1, 20, 2), dtype=torch.float64)
    uF[..., 1] = 0.05  # a steering step [rad]
    out = {}
    for actuator in ("lag", "none"):
        model = _model(actuator=actuator, use_residual=False)
        with torch.no_grad():
            out[actuator] = model.rollout(xh, uh, uF, DT)[0].numpy()
    r_lag, r_none = out["lag"][:, 5], out["none"][:, 5]
    assert abs(r_lag[0]) < 0.5 * abs(r_none[0])  # steering lags (and is rate limited)
    np.testing.assert_allclose(r_lag[-5:], r_none[-5:], rtol=0.02)  # same steady state


def test_training_takes_episodes_of_different_lengths() -> None:
    X, U = _trajectories(P0, 3, 40, seed=10)
    episodes = [(X[0], U[0]), (X[1, :25], U[1, :25]), (X[2, :6], U[2, :6])]  # last: too short
    model = _model(epochs=1, batch_size=16, multistep_horizon=3, eval_horizon=5)
    report = train_dynamics(model, episodes)
    assert report.n_windows == (40 - 4 - 3) + (25 - 4 - 3)
    assert report.rmse_after.n_windows == (40 - 4 - 5) + (25 - 4 - 5)
    with pytest.raises(ValueError, match="long enough"):
        evaluate_rmse(model, [(X[2, :6], U[2, :6])])
