"""The learned decision policy π(ξ_d | s_t) (S5.1, S7.4): SAC with the CQL regulariser and a
BC term, trained offline on transitions D; deployed as its deterministic mean.

Networks (torch, :class:`PolicyNetworks`): a tanh-Gaussian actor a = tanh(μ(s) + σ(s) ε),
a ∈ [−1, 1]² (the action of :mod:`racing.planning.policy_state`), and twin critics Q_1, Q_2
with Polyak-averaged targets. One update (:meth:`OfflineSAC.update`) on a batch (s, a, r, s',
done) of D:

* critic (eq. supp_cql_loss): the TD error to y = r + γ (1 − done) (min_i Q̄_i(s', a') −
  α log π(a'|s')), a' ~ π(·|s'), plus α_CQL (log Σ exp Q(s, ã) over ã from a uniform and
  from π − Q(s, a)): Q is pushed down on actions the data does not hold;
* actor (eq. supp_policy_loss): α log π(ã|s) − min_i Q_i(s, ã) / |Q̄| + λ_BC ‖μ(s) − a‖²
  (the Q term normalised by its batch mean magnitude, so λ_BC has one meaning whatever the
  reward scale);
* temperature: α tuned to the target entropy −|A|.

With ``cql_alpha = 0`` and ``bc_weight = 0`` this is plain SAC (the ``sac`` baseline, which
is trained online); with ``bc_only`` the actor is fitted to the data's actions alone (the
``bc`` baseline). :class:`MeanActor` is the numpy forward pass of the trained actor's mean
that the planner runs (no torch in the service).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "MeanActor",
    "OfflineSAC",
    "PolicyNetworks",
    "SACSettings",
    "Transitions",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SACSettings:
    """Sizes and weights of the learner (engineering choices; the paper gives the form)."""

    hidden: tuple[int, ...] = (128, 128)  # [-] units per hidden layer (actor and critics)
    gamma: float = 0.9  # [-] discount per transition (transitions of 1 s: ~10 s ahead)
    tau: float = 0.005  # [-] Polyak rate of the target critics
    lr: float = 3e-4  # [-] Adam step of every network
    batch: int = 256  # [-] transitions per update
    cql_alpha: float = 1.0  # [-] α_CQL; 0: no conservative term
    cql_samples: int = 10  # [-] sampled actions per state in the log-sum-exp
    bc_weight: float = 2.5  # [-] λ_BC; 0: no BC term
    bc_only: bool = False  # [-] the actor is fitted to the data's actions only (no critic)
    log_std_range: tuple[float, float] = (-5.0, 1.0)  # [-] clamp of the actor's log σ
    init_alpha: float = 0.1  # [-] initial temperature

    def __post_init__(self) -> None:
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError("SACSettings.hidden must be positive layer sizes")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError("SACSettings.gamma must be in [0, 1)")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError("SACSettings.tau must be in (0, 1]")
        for name in ("lr", "init_alpha"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"SACSettings.{name} must be > 0")
        for name in ("cql_alpha", "bc_weight"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"SACSettings.{name} must be >= 0")
        if self.batch < 2 or self.cql_samples < 1:
            raise ValueError("SACSettings: need batch >= 2 and cql_samples >= 1")


@dataclass(frozen=True)
class Transitions:
    """D: N transitions (s, a, r, s', done) of ``STATE_DIM`` states and 2-d actions."""

    s: FloatArray  # (N, S)
    a: FloatArray  # (N, 2) in [−1, 1]
    r: FloatArray  # (N,)
    s_next: FloatArray  # (N, S)
    done: FloatArray  # (N,) 1.0 where the episode ended in that transition
    source: npt.NDArray[np.int8] = field(default_factory=lambda: np.zeros(0, dtype=np.int8))
    a_expert: FloatArray | None = None  # (N, 2) a^e of the BC term (None: the data's a)

    def __post_init__(self) -> None:
        n = self.s.shape[0]
        if self.s.ndim != 2 or self.s_next.shape != self.s.shape:
            raise ValueError(
                f"s and s' must be (N, S) alike, got {self.s.shape}, {self.s_next.shape}"
            )
        if self.a.shape != (n, 2) or self.r.shape != (n,) or self.done.shape != (n,):
            raise ValueError("a (N, 2), r (N,) and done (N,) must match s (N, S)")
        if not (np.all(np.isfinite(self.s)) and np.all(np.isfinite(self.r))):
            raise ValueError("transitions contain NaN or infinite values")
        if np.any(np.abs(self.a) > 1.0 + 1e-9):
            raise ValueError("actions must lie in [-1, 1]")
        if self.a_expert is not None and (
            self.a_expert.shape != (n, 2) or np.any(np.abs(self.a_expert) > 1.0 + 1e-9)
        ):
            raise ValueError("a_expert must be (N, 2) in [-1, 1] like a")

    @property
    def expert(self) -> FloatArray:
        """a^e (N, 2): the demonstrations of the BC term."""
        return self.a if self.a_expert is None else self.a_expert

    @property
    def N(self) -> int:
        return int(self.s.shape[0])

    @staticmethod
    def concat(parts: list[Transitions]) -> Transitions:
        if not parts:
            raise ValueError("no transitions to join")
        return Transitions(
            s=np.concatenate([p.s for p in parts]),
            a=np.concatenate([p.a for p in parts]),
            r=np.concatenate([p.r for p in parts]),
            s_next=np.concatenate([p.s_next for p in parts]),
            done=np.concatenate([p.done for p in parts]),
            source=np.concatenate([_source(p) for p in parts]),
            a_expert=np.concatenate([p.expert for p in parts]),
        )


def _item(x: Any) -> float:
    return float(x.detach())


def _source(p: Transitions) -> npt.NDArray[np.int8]:
    return p.source if p.source.size == p.N else np.zeros(p.N, dtype=np.int8)


def _mlp(n_in: int, n_out: int, hidden: tuple[int, ...]) -> Any:
    import torch.nn as nn

    layers: list[Any] = []
    d = n_in
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, n_out))
    return nn.Sequential(*layers)


class PolicyNetworks:
    """Actor, twin critics and their targets (torch modules) for states of ``state_dim``."""

    def __init__(self, state_dim: int, settings: SACSettings, seed: int = 0) -> None:
        import torch

        torch.manual_seed(seed)
        self.state_dim = state_dim
        self.settings = settings
        self.actor = _mlp(state_dim, 4, settings.hidden)  # μ (2), log σ (2)
        self.q1 = _mlp(state_dim + 2, 1, settings.hidden)
        self.q2 = _mlp(state_dim + 2, 1, settings.hidden)
        self.q1_target = copy.deepcopy(self.q1)
        self.q2_target = copy.deepcopy(self.q2)
        self.log_alpha = torch.tensor(math.log(settings.init_alpha), requires_grad=True)

    def sample(self, s: Any) -> tuple[Any, Any, Any]:
        """(a, log π(a|s), tanh μ) for states s (B, S): the reparameterised tanh-Gaussian."""
        import torch

        out = self.actor(s)
        mu, log_std = out[:, :2], out[:, 2:]
        lo, hi = self.settings.log_std_range
        log_std = torch.clamp(log_std, lo, hi)
        std = log_std.exp()
        u = mu + std * torch.randn_like(mu)
        a = torch.tanh(u)
        # log N(u; μ, σ) − Σ log(1 − tanh² u), the latter in its stable softplus form
        logp = (-0.5 * ((u - mu) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(1)
        logp = logp - (2.0 * (math.log(2.0) - u - torch.nn.functional.softplus(-2.0 * u))).sum(1)
        return a, logp, torch.tanh(mu)

    def q(self, s: Any, a: Any, *, target: bool = False) -> tuple[Any, Any]:
        import torch

        x = torch.cat((s, a), dim=1)
        n1, n2 = (self.q1_target, self.q2_target) if target else (self.q1, self.q2)
        return n1(x).squeeze(1), n2(x).squeeze(1)

    def mean_actor(self) -> MeanActor:
        """The deterministic deployment actor (numpy) a = tanh(μ(s))."""
        layers = [m for m in self.actor if hasattr(m, "weight")]
        return MeanActor(
            weights=[m.weight.detach().double().numpy().copy() for m in layers],
            biases=[m.bias.detach().double().numpy().copy() for m in layers],
            log_std_range=self.settings.log_std_range,
        )


class OfflineSAC:
    """SAC + CQL + BC updates on a fixed D (module docstring)."""

    def __init__(self, data: Transitions, settings: SACSettings | None = None, seed: int = 0):
        import torch

        self.settings = st = settings or SACSettings()
        self.nets = PolicyNetworks(data.s.shape[1], st, seed)
        self.gen = torch.Generator().manual_seed(seed)
        self.use(data)
        n = self.nets
        self.opt_actor = torch.optim.Adam(n.actor.parameters(), lr=st.lr)
        self.opt_q = torch.optim.Adam([*n.q1.parameters(), *n.q2.parameters()], lr=st.lr)
        self.opt_alpha = torch.optim.Adam([n.log_alpha], lr=st.lr)
        self.target_entropy = -2.0

    def use(self, data: Transitions) -> None:
        """Train on ``data`` from now on (a replay buffer that grew, online)."""
        import torch

        self.data = data
        self._t = {
            k: torch.as_tensor(getattr(data, k), dtype=torch.float32)
            for k in ("s", "a", "r", "s_next", "done", "expert")
        }

    def _batch(self) -> dict[str, Any]:
        import torch

        i = torch.randint(0, self.data.N, (self.settings.batch,), generator=self.gen)
        return {k: v[i] for k, v in self._t.items()}

    def update(self) -> dict[str, float]:
        """One gradient step of critic, actor and temperature; the losses."""
        import torch

        st, n = self.settings, self.nets
        b = self._batch()
        s, a, r, s2, done, a_e = b["s"], b["a"], b["r"], b["s_next"], b["done"], b["expert"]
        out: dict[str, float] = {}
        if st.bc_only:
            _, _, mean = n.sample(s)
            loss = ((mean - a_e) ** 2).sum(1).mean()
            self.opt_actor.zero_grad()
            loss.backward()
            self.opt_actor.step()
            return {"bc": _item(loss)}
        alpha = n.log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2, _ = n.sample(s2)
            t1, t2 = n.q(s2, a2, target=True)
            y = r + st.gamma * (1.0 - done) * (torch.min(t1, t2) - alpha * logp2)
        q1, q2 = n.q(s, a)
        td = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
        loss_q = td
        if st.cql_alpha > 0.0:
            B, m = s.shape[0], st.cql_samples
            s_rep = s.repeat_interleave(m, 0)
            a_rand = torch.rand(B * m, 2, generator=self.gen) * 2.0 - 1.0
            with torch.no_grad():
                a_pi, logp_pi, _ = n.sample(s_rep)
            qr1, qr2 = n.q(s_rep, a_rand)
            qp1, qp2 = n.q(s_rep, a_pi)
            # importance weights of the two proposals: uniform density 1/4 on [−1, 1]², π
            lu = math.log(0.25)
            cat1 = torch.cat(((qr1 - lu).view(B, m), (qp1 - logp_pi).view(B, m)), 1)
            cat2 = torch.cat(((qr2 - lu).view(B, m), (qp2 - logp_pi).view(B, m)), 1)
            gap = (torch.logsumexp(cat1, 1) - q1).mean() + (torch.logsumexp(cat2, 1) - q2).mean()
            loss_q = loss_q + st.cql_alpha * gap
            out["cql_gap"] = _item(gap)
        self.opt_q.zero_grad()
        loss_q.backward()
        self.opt_q.step()

        a_new, logp, mean = n.sample(s)
        qn1, qn2 = n.q(s, a_new)
        qn = torch.min(qn1, qn2)
        scale = qn.abs().mean().detach().clamp_min(1e-3)
        loss_pi = (alpha * logp - qn / scale).mean()
        if st.bc_weight > 0.0:
            bc = ((mean - a_e) ** 2).sum(1).mean()
            loss_pi = loss_pi + st.bc_weight * bc
            out["bc"] = _item(bc)
        self.opt_actor.zero_grad()
        loss_pi.backward()
        self.opt_actor.step()

        loss_alpha = -(n.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.opt_alpha.zero_grad()
        loss_alpha.backward()
        self.opt_alpha.step()

        with torch.no_grad():
            for net, tgt in ((n.q1, n.q1_target), (n.q2, n.q2_target)):
                for p, pt in zip(net.parameters(), tgt.parameters(), strict=True):
                    pt.mul_(1.0 - st.tau).add_(st.tau * p)
        out.update(td=_item(td), actor=_item(loss_pi), alpha=_item(alpha), q=_item(qn.mean()))
        return out

    def train(
        self, steps: int, *, every: int = 100, progress: Callable[[int, int], None] | None = None
    ) -> list[dict[str, float]]:
        """``steps`` updates; the mean losses of each block of ``every`` (the curves)."""
        curves: list[dict[str, float]] = []
        acc: dict[str, list[float]] = {}
        for i in range(1, steps + 1):
            for k, v in self.update().items():
                acc.setdefault(k, []).append(v)
            if i % every == 0 or i == steps:
                curves.append({"step": float(i), **{k: float(np.mean(v)) for k, v in acc.items()}})
                acc = {}
                if progress is not None:
                    progress(i, steps)
        return curves


@dataclass(frozen=True)
class MeanActor:
    """a = tanh(μ(s)) of a trained actor, in numpy (ReLU MLP, the last layer's first two
    outputs are μ)."""

    weights: list[FloatArray]  # per layer (out, in)
    biases: list[FloatArray]  # per layer (out,)

    log_std_range: tuple[float, float] = (-5.0, 1.0)  # [-] the clamp the actor trained with

    def _head(self, s: npt.ArrayLike) -> FloatArray:
        h = np.asarray(s, dtype=np.float64)
        for i, (W, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ W.T + b
            if i < len(self.weights) - 1:
                h = np.maximum(h, 0.0)
        return h

    def __call__(self, s: npt.ArrayLike) -> FloatArray:
        """(…, 2) actions tanh μ(s) for states (…, S)."""
        return np.asarray(np.tanh(self._head(s)[..., :2]), dtype=np.float64)

    def sample(self, s: npt.ArrayLike, rng: np.random.Generator) -> FloatArray:
        """(…, 2) actions drawn from π(·|s) = tanh N(μ(s), σ(s)²) (exploration online);
        an actor without a σ head (2 outputs) returns its mean."""
        h = self._head(s)
        if h.shape[-1] < 4:
            return np.asarray(np.tanh(h[..., :2]), dtype=np.float64)
        std = np.exp(np.clip(h[..., 2:4], *self.log_std_range))
        return np.asarray(np.tanh(h[..., :2] + std * rng.standard_normal(std.shape)))

    @property
    def state_dim(self) -> int:
        return int(self.weights[0].shape[1])

    def arrays(self) -> dict[str, FloatArray]:
        out: dict[str, FloatArray] = {}
        for i, (W, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            out[f"W{i}"], out[f"b{i}"] = W, b
        return out

    @classmethod
    def from_arrays(cls, arrays: Any) -> MeanActor:
        n = sum(1 for k in arrays if str(k).startswith("W"))
        if n == 0:
            raise ValueError("no actor layers in the file")
        return cls(
            weights=[np.asarray(arrays[f"W{i}"], dtype=np.float64) for i in range(n)],
            biases=[np.asarray(arrays[f"b{i}"], dtype=np.float64) for i in range(n)],
        )


def settings_dict(st: SACSettings) -> dict[str, Any]:
    return asdict(st)
