"""The world-model service: LocalBus with the simulator, the HTTP API (incl. schemathesis), and
a process over real Zenoh. A small untrained bundle stands in for the shipped weights so the
tests do not depend on a training run; one test loads the shipped bundle itself."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from racing.track import load_track
from racing.world_model import DEFAULT_BUNDLE, load_bundle
from schemas import (
    ControlCommand,
    EgoState,
    Envelope,
    Prediction,
    RolloutReply,
    RolloutRequest,
    TrackedObjects,
    decode,
    encode,
    key,
)
from services.harness.stack import TruthRelay
from services.harness.synthetic import candidate_set
from services.nodes.world_model.node import (
    WorldModelCore,
    WorldModelNode,
    WorldModelServiceSettings,
    parser,
)
from services.runtime import LocalBus, Node
from tests.openapi import assert_no_server_error
from tests.services.runtime.test_zenoh_bus import alive, wait_for

TRACK = load_track("yas_north")


@pytest.fixture(scope="module")
def core(tiny_bundle: Path) -> WorldModelCore:
    return WorldModelCore(load_bundle(tiny_bundle), TRACK)


def _ego(s: float = 300.0, v: float = 30.0, track: Any = TRACK) -> EgoState:
    p = track.to_cartesian(s, 0.0)
    return EgoState(
        x=float(p.x),
        y=float(p.y),
        psi=float(p.psi),
        vx=v,
        vy=0.0,
        r=0.0,
        s=s,
        l=0.0,
        cov=np.zeros((6, 6)),
    )


def _ego_json(e: EgoState) -> dict[str, float]:
    return {k: getattr(e, k) for k in ("x", "y", "psi", "vx", "vy", "r", "s", "l")}


# ---- LocalBus ------------------------------------------------------------------------------
class _Client(Node):
    name = "client"

    def __init__(self, predictions: bool = True) -> None:
        super().__init__()
        self.envelopes: list[Envelope] = []
        self.predictions: list[Prediction] = []
        self.egos: list[EgoState] = []
        self.objects: list[TrackedObjects] = []
        self.subscribe("wm/envelope", self.envelopes.append)
        if predictions:
            self.subscribe("wm/prediction", self.predictions.append)


@pytest.mark.parametrize("watched", [True, False], ids=["prediction-watched", "unwatched"])
def test_on_local_bus_with_the_simulator(tiny_bundle: Path, watched: bool) -> None:
    """Fed by the simulator's truth (as state/ego) and the controller's commands, the node
    publishes E_t at 10 Hz, predicts the opponents (only while someone subscribes to
    wm/prediction: the rollout is skipped otherwise) and answers wm/rollout."""
    from racing.control import ControlLoopSettings
    from services.nodes.controller import ControllerNode, ControllerSettings
    from services.nodes.sim_bridge import SimBridge, SimBridgeSettings

    bus = LocalBus(seed=0)
    client = _Client(predictions=watched)
    bus.add(client)
    bus.add(SimBridge(SimBridgeSettings(point_clouds=False, truth_hz=100, scenario_seed=0)))
    bus.add(
        ControllerNode(
            ControllerSettings(reference="raceline", state_source="ground_truth"),
            ControlLoopSettings(),
        )
    )
    bus.add(TruthRelay())  # the simulator's truth as state/ego and state/objects
    wm = bus.add(
        WorldModelNode(WorldModelServiceSettings(models=str(tiny_bundle), http_port=0), track=TRACK)
    )
    bus.run_for(3.0)
    assert 25 <= len(client.envelopes) <= 35  # 10 Hz
    assert client.envelopes[-1].rho_a > 0
    assert wm.ready
    rollouts = len(wm.core.rollout_ms)  # type: ignore[union-attr]
    if watched:
        assert len(client.predictions) >= 10 and rollouts >= 10
    else:
        assert rollouts == 0
    ego = wm.core.online.world_state(wm.core.now)  # type: ignore[union-attr]
    s0, l0 = ego.ego_frenet
    cands = candidate_set(s0, l0, float(ego.x[3]))
    reply = client.query(
        "wm/rollout",
        RolloutRequest(ego=_ego(s0, float(ego.x[3])), objects=TrackedObjects(), candidates=cands),
    )
    assert isinstance(reply, RolloutReply)
    assert reply.ego.shape == (36, 31, 6) and reply.eta_env.shape == (36, 30)
    assert np.all(np.isfinite(reply.ego)) and reply.model == "world_model/test"


# ---- HTTP ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def http(core: WorldModelCore) -> Any:
    from fastapi.testclient import TestClient

    from services.nodes.world_model.http import create_app

    return TestClient(create_app(core))


def _rollout_body(K: int = 4, H: int = 30, **extra: Any) -> dict[str, Any]:
    e = _ego()
    base = candidate_set(e.s, e.l, e.vx, H=H)
    cands = np.concatenate([base] * (K // len(base) + 1))[:K]
    return {"candidates": cands.tolist(), "ego": _ego_json(e), **extra}


def test_http_rollout_envelope_predict_and_model(http: Any, core: WorldModelCore) -> None:
    body = _rollout_body(opponents=[{"id": 3, "s": 330.0, "l": 1.0, "v_s": 28.0, "v_l": 0.0}])
    r = http.post("/v1/rollout", json=body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert np.asarray(out["ego"]).shape == (4, 31, 6)
    assert np.asarray(out["opponents"]).shape == (4, 1, 31, 4) and out["opponent_ids"] == [3]
    assert np.asarray(out["eta_lim"]).shape == (4, 30)

    coarse = http.post("/v1/rollout", json=_rollout_body(H=15, dt=0.2))  # two model steps each
    assert coarse.status_code == 200 and np.asarray(coarse.json()["ego"]).shape == (4, 16, 6)

    e1 = http.get("/v1/envelope", params={"v": 50}).json()
    e_half = http.get("/v1/envelope", params={"v": 50, "mu": 0.5}).json()
    assert e_half["a_y_max"] == pytest.approx(0.5 * e1["a_y_max"], rel=1e-9)
    cold = http.get("/v1/envelope", params={"v": 50, "tire_temp": 30}).json()
    assert cold["a_y_max"] < e1["a_y_max"] and cold["psi_temp"] < 1.0

    p = http.post("/v1/predict/ego", json={"ego": _ego_json(_ego()), "controls": [[0.0, 0.0]] * 5})
    assert p.status_code == 200 and np.asarray(p.json()["states"]).shape == (6, 6)

    m = http.get("/v1/model").json()
    assert m["model"] == "world_model/test" and m["data"]["train"]["data_hash"] == "0" * 64
    assert m["limits"]["K_max"] == core.settings.K_max


@pytest.mark.parametrize(
    ("path", "body", "status", "words"),
    [
        ("/v1/rollout", _rollout_body(K=65), 413, "limits"),
        ("/v1/rollout", _rollout_body(H=61), 413, "limits"),
        ("/v1/rollout", {"candidates": [[[1.0, 2.0]]], "ego": _ego_json(_ego())}, 422, "(K, H, 3)"),
        ("/v1/rollout", {"candidates": [[[300.0, 0.0, 30.0]], []]}, 422, "(K, H, 3)"),
        ("/v1/rollout", {"candidates": []}, 422, ""),
        ("/v1/rollout", {"candidates": [[[300.0, 0.0, 30.0]]]}, 409, "no ego state"),
        ("/v1/rollout", _rollout_body(dt=0.07), 422, "multiple"),
        ("/v1/rollout", {**_rollout_body(), "surprise": 1}, 422, "surprise"),
        (
            "/v1/predict/ego",
            {"ego": _ego_json(_ego()), "controls": [[0.0, 0.0]] * 10_000},
            413,
            "limit",
        ),
        ("/v1/predict/ego", {"ego": _ego_json(_ego()), "controls": [[0.0]]}, 422, ""),
    ],
)
def test_http_rejects_bad_requests_with_4xx_and_says_why(
    http: Any, path: str, body: dict[str, Any], status: int, words: str
) -> None:
    r = http.post(path, json=body)
    assert r.status_code == status, r.text[:300]
    assert words in r.text


def test_http_rejects_non_finite_numbers_and_bad_queries(http: Any) -> None:
    body = json.dumps(_rollout_body()).replace("30.0", "NaN", 1)
    r = http.post("/v1/rollout", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert (
        http.post(
            "/v1/rollout", content=b"{not json", headers={"content-type": "application/json"}
        ).status_code
        == 422
    )
    for q in ({"v": -1}, {"v": "fast"}, {"v": 50, "mu": 0}, {}, {"v": "nan"}):
        assert http.get("/v1/envelope", params=q).status_code == 422, q


@pytest.mark.parametrize("mu", ["5e-324", "1e-300", "0.0099"])
def test_http_envelope_rejects_a_friction_that_underflows(http: Any, mu: str) -> None:
    """Schemathesis found it: μ = 5e-324 passed ``mu > 0`` and, with ε = 100, ρ_a underflowed
    to 0 and the envelope raised (a 500). μ below 0.01 is now a 422 that names the bound."""
    r = http.get("/v1/envelope", params={"v": 50, "mu": mu, "eps_wm": 100})
    assert r.status_code == 422 and "0.01" in r.text, r.text
    body = _rollout_body(mu=float(mu))
    assert http.post("/v1/rollout", json=body).status_code == 422
    ok = http.get("/v1/envelope", params={"v": 50, "mu": 0.01, "eps_wm": 100})
    assert ok.status_code == 200 and ok.json()["rho_a"] > 0.0


def test_http_envelope_answers_422_when_the_factors_leave_no_envelope(tiny_bundle: Path) -> None:
    """Allowed inputs whose ρ_a still underflows (a bundle with a steep λ_wm): a 422 that
    says why, not a 500."""
    from dataclasses import replace

    from fastapi.testclient import TestClient

    from services.nodes.world_model.http import create_app

    steep = WorldModelCore(load_bundle(tiny_bundle), TRACK)
    steep.online.settings = replace(steep.online.settings, lambda_wm=50.0)
    r = TestClient(create_app(steep)).get(
        "/v1/envelope", params={"v": 50, "mu": 0.01, "eps_wm": 100}
    )
    assert r.status_code == 422 and "no envelope for these factors" in r.text


def test_http_is_on_loopback_and_behind_the_guards(core: WorldModelCore) -> None:
    """Loopback by default; as ``serve_in_thread`` serves it: a realistic request (36 × 30
    with 4 opponents, ~48 KiB) is far under the 1 MiB body limit, 20 POSTs in a burst pass
    and the 21st is 429 while the clock stands still, and no cross-origin preflight gets a
    CORS header."""
    from fastapi.testclient import TestClient

    from services.nodes.world_model.http import create_app
    from services.runtime.http_guard import protect
    from services.runtime.settings import settings_from_args

    assert WorldModelServiceSettings().http_host == "127.0.0.1"
    args = parser().parse_args(["--http-post-hz", "2", "--cors-origins", "http://localhost:3000"])
    g = settings_from_args(WorldModelServiceSettings, args).http_guard()
    assert (g.post_hz, g.cors_origins) == (2.0, ("http://localhost:3000",))
    g = WorldModelServiceSettings().http_guard()
    assert (g.max_body_bytes, g.post_hz, g.post_burst, g.cors_origins) == (1 << 20, 10.0, 20, ())
    opponents = [
        {"id": j, "s": 330.0 + 10 * j, "l": 1.0, "v_s": 28.0, "v_l": 0.0} for j in range(4)
    ]
    body = json.dumps(_rollout_body(K=36, opponents=opponents)).encode()
    assert 30_000 < len(body) < g.max_body_bytes // 8

    c = TestClient(protect(create_app(core), g, clock=lambda: 1.0))
    json_ct = {"content-type": "application/json"}
    assert c.post("/v1/rollout", content=body, headers=json_ct).status_code == 200
    big = c.post("/v1/rollout", content=b" " * (g.max_body_bytes + 1), headers=json_ct)
    assert big.status_code == 413 and "bytes" in big.json()["detail"]
    small = {"ego": _ego_json(_ego()), "controls": [[0.0, 0.0]]}
    codes = [c.post("/v1/predict/ego", json=small).status_code for _ in range(19)]
    assert codes == [200] * 18 + [429]  # the rollout and the 413 took two of the 20
    assert int(c.post("/v1/predict/ego", json=small).headers["retry-after"]) >= 1
    assert c.get("/v1/model").status_code == 200  # reads are not limited
    pre = c.options(
        "/v1/rollout",
        headers={"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"},
    )
    assert "access-control-allow-origin" not in pre.headers and pre.status_code < 500


def test_schemathesis_finds_no_server_error(core: WorldModelCore) -> None:
    """Property-based requests generated from the OpenAPI document: never a 5xx."""
    from services.nodes.world_model.http import create_app

    assert_no_server_error(
        create_app(core),
        {"POST /v1/rollout", "GET /v1/envelope", "POST /v1/predict/ego", "GET /v1/model"},
        max_examples=30,
    )


def test_the_shipped_bundle_loads_and_names_its_data() -> None:
    b = load_bundle(DEFAULT_BUNDLE)
    command = b.metadata["command"]
    assert command.startswith(("limitrace train world-model", "limitrace refine"))
    if command.startswith("limitrace refine"):  # a refinement round, its run's summary beside
        import json

        summary = json.loads((DEFAULT_BUNDLE.parent / "refine" / "summary.json").read_text())
        assert b.metadata["envelope"]["refine_round"] == summary["rounds"]
    assert len(b.metadata["data"]["train"]["data_hash"]) == 64
    assert b.dynamics.kernel().dt == pytest.approx(0.1)


@pytest.mark.parametrize("circuit", ["monza", "file"])
def test_one_bundle_predicts_on_any_circuit(
    tiny_bundle: Path, tmp_path: Path, circuit: str
) -> None:
    """The bundle holds no circuit: the server builds its interaction model's context from
    the track it is given (a shipped one, or a TUM-layout file that is not shipped) and
    predicts the opponents there."""
    import shutil

    from racing.track.io import TUM_DIR
    from racing.world_model import WorldState

    if circuit == "file":
        shutil.copy(TUM_DIR / "Zandvoort.csv", tmp_path / "some_circuit.csv")
        track = load_track(tmp_path / "some_circuit.csv")
    else:
        track = load_track(circuit)
    core = WorldModelCore(load_bundle(tiny_bundle), track)
    assert core.interaction.context.name == track.name
    assert core.interaction.track_length == pytest.approx(track.L)
    s0, v0 = 400.0, 40.0
    ego = _ego(s0, v0, track)
    w = core.world_state(ego)
    w = WorldState(
        w.x_hist, w.u_hist, w.ego_frenet, np.array([[s0 + 20.0, 1.0, 38.0, 0.0]]), np.array([7])
    )
    f = core.rollout(w, candidate_set(s0, 0.0, v0), 0.1)
    assert f.opponents.shape == (36, 1, 31, 4) and np.all(np.isfinite(f.opponents))
    # the opponent moves along this circuit: s wraps at its L
    assert np.all((f.opponents[..., 0] >= 0.0) & (f.opponents[..., 0] < track.L))


def test_a_request_just_ahead_of_the_history_keeps_its_inputs(tiny_bundle: Path) -> None:
    """The planner's ego is up to a model step newer than the server's last sample: the
    rollout starts from the server's history and commands with the caller's present, not
    from a made-up steady history with zero inputs (a cornering car would run wide)."""
    core = WorldModelCore(load_bundle(tiny_bundle), TRACK)
    dt, h = core.dynamics.dt, core.dynamics.h
    for i in range(h):
        core.online.on_command(1.0, 0.05)
        core.online.on_ego(_ego(300.0 + 40.0 * dt * i, 40.0), i * dt)
    core.now = (h - 1) * dt + 0.05
    newer = _ego(300.0 + 40.0 * dt * (h - 0.5), 40.0)
    w = core.world_state(newer)
    np.testing.assert_allclose(w.u_hist[-1], [1.0, 0.05])
    assert w.ego_frenet == (newer.s, newer.l) and w.x[0] == pytest.approx(newer.x)
    # a car somewhere else: a steady history, still with the latest command held
    far = core.world_state(_ego(900.0, 40.0))
    np.testing.assert_allclose(far.u_hist, np.tile([1.0, 0.05], (h, 1)))


def test_a_missing_bundle_names_the_command_that_builds_it(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="limitrace train world-model"):
        load_bundle(tmp_path)


# ---- a process over real Zenoh ---------------------------------------------------------------
@pytest.mark.fleet
def test_world_model_process_over_zenoh(
    router_endpoint: str, client_session: Any, tiny_bundle: Path
) -> None:
    from tests.conftest import free_port

    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services",
            "run",
            "world_model",
            "--connect",
            router_endpoint,
            "--models",
            str(tiny_bundle),
            "--http-port",
            str(port),
            "--http-host",
            "127.0.0.1",
            "--track-timeout-s",
            "0.2",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        wait_for(lambda: alive(client_session, "world_model"), 40, "the world model's token")
        e = _ego()
        req = RolloutRequest(
            ego=e, objects=TrackedObjects(), candidates=candidate_set(e.s, e.l, e.vx)
        )

        def ask() -> RolloutReply | None:
            for r in client_session.get(key("wm/rollout"), payload=encode(req), timeout=5.0):
                if r.ok is not None:
                    return decode(bytes(r.ok.payload.to_bytes()), RolloutReply)
            return None

        reply = wait_for(ask, 20, "a wm/rollout reply")
        assert reply.ego.shape == (36, 31, 6)
        bad = [r for r in client_session.get(key("wm/rollout"), payload=b"junk", timeout=5.0)]
        assert bad and bad[0].err is not None  # an error reply, and the node lives on
        t_end = time.monotonic() + 20
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/v1/model", timeout=2) as f:
                    assert json.loads(f.read())["model"] == "world_model/test"
                break
            except OSError:
                if time.monotonic() > t_end:
                    raise
                time.sleep(0.3)
        # commands flow in without a complaint
        client_session.put(key("control/command"), encode(ControlCommand(a_x=0.0, delta=0.0)))
    finally:
        proc.send_signal(signal.SIGTERM)
        out = proc.communicate(timeout=15)[0]
    assert proc.returncode == 0, out
