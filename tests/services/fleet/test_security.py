"""The fleet's Zenoh identities and access control (services/fleet/security.py), over real
Zenoh with the router configuration the launcher runs: who may join, and who may say what."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
import zenoh

from schemas import (
    TOPICS,
    ControlCommand,
    Imu,
    SafetyRequest,
    TrackGeometry,
    TrackRequest,
    encode,
    key,
)
from services.fleet.compose import DEFAULT_COMPOSE, load_compose
from services.fleet.launcher import Launcher
from services.fleet.observe import wait_until
from services.fleet.security import (
    ADMIN,
    OBSERVER,
    access_control,
    fleet_identities,
    prepare_secrets,
    users_file,
)
from services.runtime import ZenohSettings, zenoh_config
from services.runtime.zenoh_bus import credentials_file
from tests.conftest import free_port

SETTLE_S = 0.5  # [s] for declarations to reach the router and the other sessions


def _wait(cond: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    return wait_until(cond, timeout_s, poll_s=0.02)


def test_the_acl_lets_each_service_put_only_what_the_topic_table_says_it_produces() -> None:
    fleet = load_compose(DEFAULT_COMPOSE, env={})
    ids = fleet_identities(fleet)
    assert {"controller", "dashboard", "sim_bridge", "launcher", OBSERVER, ADMIN} <= set(ids)
    assert "controller_b" not in ids  # a swap slot is its service
    acl = access_control("ego", ids)
    assert acl["default_permission"] == "deny"
    puts: dict[str, set[str]] = {}
    for rule in acl["rules"]:
        if "put" in rule["messages"] and rule["flows"] == ["ingress"]:
            who = rule["id"].split("-")[0]
            puts.setdefault(who, set()).update(rule["key_exprs"])
    assert puts["controller"] >= {key("control/command"), key("control/diagnostics")}
    assert key("control/command") not in puts["dashboard"] | puts["planner"]
    assert {who for who, keys in puts.items() if key("safety/request") in keys} == {"dashboard"}
    sensors = {t for t in TOPICS if t.startswith(("sensors/", "sim/")) and TOPICS[t].kind == "pub"}
    for who, keys in puts.items():
        mine = {k for k in keys if any(k == key(t) for t in sensors)}
        assert not mine or who == "sim_bridge", (who, mine)
    assert OBSERVER not in puts  # the observer puts nothing
    assert all(key(f"fleet/active/{who}") not in puts[other] for who in puts for other in puts
               if other != who and who not in ("admin",))  # fmt: skip


def test_compose_hands_each_service_its_own_identity(repo_root: Path) -> None:
    """compose and the launcher in step: every service's container holds its identity's
    secret, the top level lists every identity the secrets folder makes, and the router
    runs the generated configuration."""
    doc = yaml.safe_load((repo_root / "deploy" / "compose.yaml").read_text())
    fleet = load_compose(repo_root / "deploy" / "compose.yaml", env={})
    for spec in fleet.services:
        assert doc["services"][spec.name]["secrets"] == [f"zenoh_{spec.swaps}"], spec.name
        assert spec.environment["LIMITRACE_SECRETS"] == "/run/secrets"
    top = doc["secrets"]
    assert {f"zenoh_{s.swaps}" for s in fleet.services} | {"zenoh_users", "zenoh_router_config"} \
        == set(top)  # fmt: skip
    assert all(v["file"] == f"./secrets/{k}" for k, v in top.items())
    router = doc["services"][fleet.router_service]
    assert router["command"] == ["-c", "/run/secrets/zenoh_router_config"]
    assert set(router["secrets"]) == {"zenoh_router_config", "zenoh_users"}
    # the image is built from the repository (COPY deploy …): the secrets stay out of it
    ignored = (repo_root / ".dockerignore").read_text().split()
    assert "deploy/secrets" in ignored and ".git" in ignored


class _Router:
    """The router ``limitrace up`` embeds, on a free port, with a fresh secrets folder."""

    def __init__(self, folder: Path) -> None:
        fleet = load_compose(DEFAULT_COMPOSE, env={})
        self.folder = prepare_secrets(fleet, folder, "ego")
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        fleet = type(fleet)(fleet.services, self.endpoint, fleet.router_service)
        launcher = Launcher(fleet, env={"LIMITRACE_SECRETS": str(self.folder)})
        self.router = zenoh.open(zenoh_config(launcher.router_settings()))
        self.sessions: list[Any] = []

    def settings(self, identity: str | None) -> ZenohSettings:
        cred = "" if identity is None else str(credentials_file(self.folder, identity))
        return ZenohSettings(connect=(self.endpoint,), credentials=cred)

    def join(self, identity: str) -> Any:
        s = zenoh.open(zenoh_config(self.settings(identity)))
        self.sessions.append(s)
        return s

    def close(self) -> None:
        for s in self.sessions:
            s.close()
        self.router.close()


@pytest.fixture
def router(tmp_path: Path) -> Iterator[_Router]:
    r = _Router(tmp_path / "secrets")
    yield r
    r.close()


@pytest.mark.fleet
def test_a_client_without_credentials_or_with_wrong_ones_cannot_open_a_session(
    router: _Router, tmp_path: Path
) -> None:
    wrong = tmp_path / "wrong"
    wrong.write_text("dashboard:not-its-password\n")
    stranger = tmp_path / "stranger"
    stranger.write_text("mallory:whatever\n")
    for creds in ("", str(wrong), str(stranger)):
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(ZenohSettings(connect=(router.endpoint,), credentials=creds)))
    router.join("dashboard").close()  # its own password opens one
    assert "dashboard:" in users_file(router.folder).read_text()


@pytest.mark.fleet
def test_the_dashboards_identity_cannot_drive_the_car(router: _Router) -> None:
    """With the dashboard's credentials, puts on control/command, sensors/imu and
    fleet/active/controller reach nobody (a subscriber with full rights receives nothing);
    its own output, safety/request, goes through, as the controller's command does."""
    got: dict[str, list[bytes]] = {}
    lock = threading.Lock()
    admin = router.join(ADMIN)

    def sink(name: str) -> Callable[[Any], None]:
        def cb(sample: Any) -> None:
            with lock:
                got.setdefault(name, []).append(bytes(sample.payload.to_bytes()))

        return cb

    names = ("control/command", "sensors/imu", "fleet/active/controller", "safety/request")
    subs = [admin.declare_subscriber(key(n), sink(n)) for n in names]
    time.sleep(SETTLE_S)
    dash = router.join("dashboard")
    forged = {
        "control/command": encode(ControlCommand(a_x=9.0, delta=0.4)),
        "sensors/imu": encode(Imu(t_meas=0.0, acc=np.zeros(3), gyro=np.zeros(3))),
        "fleet/active/controller": b"\x81\xa1x\x01",
        "safety/request": encode(SafetyRequest(mode=0, operator="o", nonce="n", signature="s")),
    }
    for _ in range(5):
        for n, payload in forged.items():
            dash.put(key(n), payload)
        time.sleep(0.05)
    assert _wait(lambda: len(got.get("safety/request", [])) == 5)
    controller = router.join("controller")
    controller.put(key("control/command"), forged["control/command"])
    assert _wait(lambda: len(got.get("control/command", [])) == 1)
    time.sleep(SETTLE_S)
    with lock:
        assert len(got["control/command"]) == 1  # the controller's, none of the dashboard's
        assert "sensors/imu" not in got and "fleet/active/controller" not in got
    for s in subs:
        s.undeclare()


@pytest.mark.fleet
def test_the_observer_reads_and_asks_but_cannot_move_the_car(router: _Router) -> None:
    """The observer receives the fleet's samples and may query sim/track, but its puts
    reach nobody and its sim/control queries reach no queryable."""
    sim = router.join("sim_bridge")
    asked: list[str] = []

    def answer(name: str) -> Callable[[Any], None]:
        def cb(query: Any) -> None:
            asked.append(name)
            query.reply(query.key_expr, b"reply")

        return cb

    qs = [sim.declare_queryable(key(n), answer(n)) for n in ("sim/track", "sim/control")]
    admin = router.join(ADMIN)
    heard: list[bytes] = []
    sub_admin = admin.declare_subscriber(key("control/command"), lambda s: heard.append(b"x"))
    observer = router.join(OBSERVER)
    seen: list[bytes] = []
    sub = observer.declare_subscriber(key("sim/clock"), lambda s: seen.append(b"x"))
    time.sleep(SETTLE_S)
    sim.put(key("sim/clock"), b"\x80")
    assert _wait(lambda: len(seen) == 1)
    assert [r.ok is not None for r in observer.get(key("sim/track"), timeout=2.0)] == [True]
    replies = list(observer.get(key("sim/control"), timeout=1.0))
    assert not [r for r in replies if r.ok is not None] and asked == ["sim/track"]
    observer.put(key("control/command"), encode(ControlCommand(a_x=1.0, delta=0.0)))
    time.sleep(SETTLE_S)
    assert heard == []
    for d in (*qs, sub, sub_admin):
        d.undeclare()


@pytest.mark.fleet
def test_a_service_asks_its_queryables_and_gets_answers(router: _Router) -> None:
    """The planner's own inputs pass: it queries sim/track and receives the reply."""
    sim = router.join("sim_bridge")
    one = np.zeros(1)
    geo = TrackGeometry(name="t", length=1.0, s=one, x=one, y=one, psi=one, kappa=one,
                        w_left=one + 1, w_right=one + 1)  # fmt: skip
    q = sim.declare_queryable(key("sim/track"), lambda query: query.reply(key("sim/track"),
                                                                          encode(geo)))  # fmt: skip
    time.sleep(SETTLE_S)
    planner = router.join("planner")
    replies = [r for r in planner.get(key("sim/track"), payload=encode(TrackRequest()), timeout=2)]
    assert [r.ok is not None for r in replies] == [True]
    q.undeclare()


def test_every_service_subscribes_and_publishes_as_the_topic_table_says(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The table the ACL is generated from is the fleet's truth: each service, built from
    its compose command, subscribes only to topics that name it a consumer, publishes only
    those that name it the producer, and answers only its own queryables."""
    import importlib

    from schemas import EVERY_SERVICE, topic
    from services.cli import SERVICES
    from services.fleet.security import READ_ALL

    fleet = load_compose(DEFAULT_COMPOSE, env={})
    for spec in fleet.services:
        if spec.slot_of:
            continue
        module = importlib.import_module(SERVICES[spec.name])
        built: list[Any] = []
        monkeypatch.setattr(
            module, "run_node", lambda node, *_a, _built=built, **_k: _built.append(node) or 0
        )
        assert spec.command[:3] == ("limitrace", "run", spec.name)
        assert module.main(list(spec.command[3:])) == 0
        (node,) = built
        assert node.name == spec.name
        for sub in node.subscriptions:
            if sub.raw:
                assert spec.name in READ_ALL, (spec.name, sub.key)
                continue
            t = topic(sub.topic)
            assert spec.name in t.consumers or EVERY_SERVICE in t.consumers, (spec.name, sub.topic)
        for name in node.publishers:
            assert topic(name).producer in (spec.name, EVERY_SERVICE), (spec.name, name)
        for q in node.queryables:
            assert topic(q.topic).producer == spec.name, (spec.name, q.topic)


@pytest.mark.fleet
def test_tls_links_the_fleet_and_refuses_an_untrusted_router(tmp_path: Path) -> None:
    """The router of ``LIMITRACE_TLS=1`` listens on tls/: a client that trusts the fleet's
    CA and brings its credentials joins and exchanges samples; one that trusts another CA,
    or speaks plain TCP to the port, does not."""
    from services.fleet.security import ensure_tls

    fleet = load_compose(DEFAULT_COMPOSE, env={})
    folder = prepare_secrets(fleet, tmp_path / "secrets", "ego")
    tls = ensure_tls(folder)
    port = free_port()
    fleet = type(fleet)(fleet.services, f"tls/127.0.0.1:{port}", fleet.router_service)
    router = zenoh.open(
        zenoh_config(Launcher(fleet, env={"LIMITRACE_SECRETS": str(folder)}).router_settings())
    )
    try:

        def settings(identity: str, ca: Path, scheme: str = "tls") -> ZenohSettings:
            return ZenohSettings(
                connect=(f"{scheme}/127.0.0.1:{port}",),
                credentials=str(credentials_file(folder, identity)),
                ca=str(ca),
            )

        got: list[bytes] = []
        reader = zenoh.open(zenoh_config(settings(ADMIN, tls.ca)))
        sub = reader.declare_subscriber(key("sim/clock"), lambda s: got.append(b"x"))
        time.sleep(SETTLE_S)
        sim = zenoh.open(zenoh_config(settings("sim_bridge", tls.ca)))
        sim.put(key("sim/clock"), b"\x80")
        assert _wait(lambda: got == [b"x"])
        other = ensure_tls(tmp_path / "other")  # another fleet's CA
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(settings(ADMIN, other.ca)))
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(settings(ADMIN, tls.ca, scheme="tcp")))
        sub.undeclare()
        sim.close()
        reader.close()
    finally:
        router.close()


def _garbage(session: Any, names: list[str], per_key: int = 40) -> int:
    rng = np.random.default_rng(7)
    n = 0
    for name in names:
        pub = session.declare_publisher(key(name))
        for i in range(per_key):
            pub.put(rng.bytes(int(rng.integers(1, 300))) if i % 2 else b"\x00garbage\xff")
            n += 1
        pub.undeclare()
    return n


@pytest.mark.fleet
def test_the_fleet_races_with_authentication_through_garbage_and_a_flood(
    tmp_path: Path, repo_root: Path
) -> None:
    """The shipped fleet under ``limitrace up`` (identities, access control) races; a flood
    of sessions with wrong credentials admits none and the car keeps driving; garbage put on
    every topic by the admin identity leaves every service alive."""
    import os
    import subprocess
    import sys

    from benchmarks.fleet import AuthFlood
    from schemas import DecodeError, GroundTruth, Mode, SafetyMode, decode
    from services.fleet.observe import parse_alive_key, stop_process, wait_listening

    folder = tmp_path / "secrets"
    port = free_port()
    env = {**os.environ, "LIMITRACE_SECRETS": str(folder), "LIMITRACE_TOKEN": "t0ken"}
    env.pop("LIMITRACE_ZENOH_CREDENTIALS", None)
    log = open(tmp_path / "fleet.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        [sys.executable, "-m", "services", "up", "--router-port", str(port)],
        stdout=log, stderr=subprocess.STDOUT, env=env, cwd=repo_root,
    )  # fmt: skip
    try:
        wait_listening(port, proc)
        endpoint = f"tcp/127.0.0.1:{port}"
        admin = zenoh.open(zenoh_config(ZenohSettings(
            connect=(endpoint,), credentials=str(credentials_file(folder, ADMIN)))))  # fmt: skip
        modes: list[SafetyMode] = []
        speeds: list[float] = []

        def on_mode(s: Any) -> None:
            with contextlib.suppress(DecodeError):  # our own garbage, later
                modes.append(decode(bytes(s.payload.to_bytes()), SafetyMode))

        def on_truth(s: Any) -> None:
            with contextlib.suppress(DecodeError):
                speeds.append(decode(bytes(s.payload.to_bytes()), GroundTruth).ego.vx)

        subs = [admin.declare_subscriber(key("safety/mode"), on_mode),
                admin.declare_subscriber(key("sim/ground_truth"), on_truth)]  # fmt: skip
        racing = lambda: bool(modes) and modes[-1].mode == Mode.normal and speeds[-1] > 5.0  # noqa: E731
        assert _wait(lambda: bool(speeds) and racing(), 240.0), (modes[-1:], speeds[-1:])
        n_before = len(speeds)
        with AuthFlood(endpoint) as flood:
            time.sleep(10.0)
        assert flood.attempts > 10 and flood.admitted == 0
        assert len(speeds) - n_before > 100  # the truth kept flowing (20 Hz) through it
        assert _wait(racing, 30.0), modes[-1:]
        names = [t.name.replace("{service}", "controller") for t in TOPICS.values()
                 if t.kind == "pub"]  # fmt: skip
        assert _garbage(admin, names) == 40 * len(names)
        time.sleep(5.0)
        alive = {a.service for r in admin.liveliness().get(key("fleet/alive/**"), timeout=3.0)
                 if r.ok is not None and (a := parse_alive_key(str(r.ok.key_expr)))}  # fmt: skip
        expected = {s.name for s in load_compose(DEFAULT_COMPOSE, env={}).services
                    if not s.profiles}  # fmt: skip
        assert expected <= alive, expected - alive
        assert proc.poll() is None
        assert b"exited" not in (tmp_path / "fleet.log").read_bytes()  # no service restarted
        for s in subs:
            s.undeclare()
        admin.close()
    finally:
        stop_process(proc)  # type: ignore[arg-type]
        log.close()


def test_compose_routers_configuration_admits_the_users_and_applies_the_acl(
    tmp_path: Path,
) -> None:
    """``zenoh_router_config`` (compose's router): the dictionary as its container sees it,
    the router's own credentials for meshed links, and the generated access control."""
    import json

    fleet = load_compose(DEFAULT_COMPOSE, env={})
    folder = prepare_secrets(fleet, tmp_path / "secrets", "ego")
    conf = json.loads((folder / "zenoh_router_config").read_text())
    usrpwd = conf["transport"]["auth"]["usrpwd"]
    assert usrpwd["dictionary_file"] == "/run/secrets/zenoh_users"
    assert f"{usrpwd['user']}:{usrpwd['password']}" == (folder / "zenoh_router").read_text().strip()
    assert conf["mode"] == "router" and conf["listen"]["endpoints"] == ["tcp/0.0.0.0:7447"]
    assert conf["access_control"] == access_control("ego", fleet_identities(fleet))
