"""SAC + CQL + BC (S7.4) against known answers: the tanh-Gaussian density, a bandit whose
best action is known, BC recovering the data's actions, and the numpy deployment actor."""

from __future__ import annotations

import numpy as np
import pytest

from racing.planning.policy import MeanActor, OfflineSAC, PolicyNetworks, SACSettings, Transitions

torch = pytest.importorskip("torch")


def _bandit(n: int, rng: np.random.Generator, best: bool = False) -> Transitions:
    """One-step episodes: s ∈ [−1, 1]³, the best action a*(s) = (0.8 s_0, −0.5 s_1),
    r = −‖a − a*‖²; actions uniform (or a* itself with ``best``)."""
    s = rng.uniform(-1.0, 1.0, (n, 3))
    target = np.stack((0.8 * s[:, 0], -0.5 * s[:, 1]), axis=1)
    a = target.copy() if best else rng.uniform(-1.0, 1.0, (n, 2))
    r = -np.sum((a - target) ** 2, axis=1)
    return Transitions(s=s, a=a, r=r, s_next=s.copy(), done=np.ones(n))


def test_the_tanh_gaussian_log_density_integrates_to_one() -> None:
    nets = PolicyNetworks(3, SACSettings(hidden=(8,)), seed=1)
    with torch.no_grad():
        a, logp, _ = nets.sample(torch.zeros(200_000, 3))
    # E_π[1 / π(a)] over the square [−1, 1]² is its area, 4
    area = float(torch.exp(-logp).mean())
    assert area == pytest.approx(4.0, rel=0.1)
    assert float(a.abs().max()) <= 1.0


def test_offline_sac_with_cql_finds_the_best_action_of_a_bandit() -> None:
    data = _bandit(2000, np.random.default_rng(0))
    learner = OfflineSAC(data, SACSettings(hidden=(32, 32), cql_alpha=0.1, bc_weight=0.0), seed=0)
    learner.train(1500, every=500)
    actor = learner.nets.mean_actor()
    s = np.random.default_rng(1).uniform(-1.0, 1.0, (500, 3))
    err = actor(s) - np.stack((0.8 * s[:, 0], -0.5 * s[:, 1]), axis=1)
    assert float(np.sqrt(np.mean(err**2))) < 0.12
    # a random action's error is ~0.8: the critic, not the data, found the optimum


def test_behaviour_cloning_recovers_the_data_actions() -> None:
    data = _bandit(3000, np.random.default_rng(2), best=True)
    learner = OfflineSAC(data, SACSettings(hidden=(64, 64), bc_only=True), seed=0)
    curves = learner.train(1500, every=500)
    assert curves[-1]["bc"] < 0.2 * curves[0]["bc"]
    s = np.random.default_rng(3).uniform(-1.0, 1.0, (300, 3))
    err = learner.nets.mean_actor()(s) - np.stack((0.8 * s[:, 0], -0.5 * s[:, 1]), axis=1)
    assert float(np.sqrt(np.mean(err**2))) < 0.08


def test_the_numpy_actor_is_the_torch_mean_and_round_trips_its_arrays() -> None:
    nets = PolicyNetworks(5, SACSettings(hidden=(16, 16)), seed=4)
    s = np.random.default_rng(5).normal(size=(40, 5))
    with torch.no_grad():
        _, _, mean = nets.sample(torch.as_tensor(s, dtype=torch.float32))
    actor = nets.mean_actor()
    np.testing.assert_allclose(actor(s), mean.numpy(), atol=1e-5)
    again = MeanActor.from_arrays(actor.arrays())
    np.testing.assert_array_equal(again(s), actor(s))
    assert again.state_dim == 5


def test_bad_transitions_say_what_is_wrong() -> None:
    ok = _bandit(10, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        Transitions(s=ok.s, a=ok.a * 3.0, r=ok.r, s_next=ok.s_next, done=ok.done)
    with pytest.raises(ValueError, match="NaN"):
        Transitions(s=ok.s, a=ok.a, r=ok.r * np.nan, s_next=ok.s_next, done=ok.done)
    with pytest.raises(ValueError, match="gamma"):
        SACSettings(gamma=1.0)


def test_the_numpy_actor_samples_the_tanh_gaussian_of_its_head() -> None:
    nets = PolicyNetworks(3, SACSettings(hidden=(8,)), seed=6)
    s = np.array([[0.3, -0.2, 0.5]])
    with torch.no_grad():
        out = nets.actor(torch.as_tensor(s, dtype=torch.float32)).numpy()[0]
    mu, std = out[:2], np.exp(np.clip(out[2:], -5.0, 1.0))
    draws = nets.mean_actor().sample(np.repeat(s, 20_000, axis=0), np.random.default_rng(0))
    u = np.arctanh(np.clip(draws, -1 + 1e-12, 1 - 1e-12))
    np.testing.assert_allclose(u.mean(0), mu, atol=4 * std.max() / np.sqrt(20_000) + 1e-3)
    np.testing.assert_allclose(u.std(0), std, rtol=0.05)
