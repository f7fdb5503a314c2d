"""The launcher runs compose.yaml as local processes; status sees them; SIGTERM stops them."""

from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

from services.cli import SERVICES, build_parser
from services.fleet.compose import ComposeError, load_compose, local_command, local_environment
from services.fleet.observe import observe_fleet, wait_listening
from services.fleet.security import ADMIN, admitted
from services.runtime import ZenohSettings
from tests.conftest import free_port


def write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "compose.yaml"
    p.write_text(textwrap.dedent(body))
    return p


def test_the_shipped_compose_file_is_runnable(repo_root: Path) -> None:
    """Every compose service has a command (and healthcheck) the launcher can run."""
    fleet = load_compose(repo_root / "deploy" / "compose.yaml", env={})
    assert fleet.router_service == "router"
    assert fleet.router_endpoint == "tcp/127.0.0.1:7447"
    parser = build_parser()
    for spec in fleet.services:
        for cmd in (spec.command, spec.healthcheck):
            if not cmd:
                continue
            assert cmd[0] == "limitrace", f"{spec.name}: {cmd} does not run limitrace"
            args = parser.parse_args(list(cmd[1:]))
            if args.command == "run":
                assert args.service in SERVICES, f"{spec.name}: no service {args.service!r}"
                importlib.import_module(SERVICES[args.service]).parser().parse_args(
                    args.service_args
                )
        env = local_environment(spec, fleet, {})
        assert "router" not in env["LIMITRACE_ZENOH_CONNECT"]


def test_compose_errors_name_the_service(tmp_path: Path) -> None:
    bad = {
        "services:\n  a:\n    image: x\n": "has no command",
        "services:\n  a:\n    command: [limitrace]\n    restart: sometimes\n": "restart",
        "services:\n  a:\n    command: [limitrace]\n    depends_on: [b]\n": "unknown service 'b'",
        "services:\n  a:\n    command: [x]\n    depends_on: [b]\n  b:\n    command: [y]\n"
        "    depends_on: [a]\n": "cycle",
        "nothing: here\n": "no 'services'",
    }
    for body, message in bad.items():
        with pytest.raises(ComposeError, match=message):
            load_compose(write(tmp_path, body), env={})


def test_interpolation_order_and_rewrite(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        services:
          router:
            image: eclipse/zenoh
            x-limitrace: {role: router, port: 7500}
          late:
            command: ["limitrace", "echo", "${TOPIC:-state/ego}"]
            depends_on: {early: {condition: service_healthy}}
            environment: {LIMITRACE_ZENOH_CONNECT: "tcp/router:7500"}
            restart: "no"
          early:
            command: limitrace echo sensors/imu
            restart: always
        """,
    )
    fleet = load_compose(path, env={})
    assert fleet.names() == ["early", "late"]
    late = fleet.services[1]
    assert late.command == ("limitrace", "echo", "state/ego")
    assert local_command(late)[:3] == [sys.executable, "-m", "services"]
    env = local_environment(late, fleet, {})
    assert env["LIMITRACE_ZENOH_CONNECT"] == "tcp/127.0.0.1:7500"
    assert (
        load_compose(path, env={"TOPIC": "sensors/gnss"}).services[1].command[-1] == "sensors/gnss"
    )


def _launch(compose: Path) -> subprocess.Popen[str]:
    # an open router: these fleets of `limitrace echo` test the launcher, and an echo joins
    # as a read-only tool (authentication: tests/services/fleet/test_security.py)
    return subprocess.Popen(
        [sys.executable, "-m", "services", "up", "--insecure", "--compose", str(compose)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


@pytest.mark.fleet
def test_launcher_runs_the_fleet_status_sees_it_sigterm_stops_it(tmp_path: Path) -> None:
    port = free_port()
    compose = write(
        tmp_path,
        f"""
        services:
          router:
            image: eclipse/zenoh
            x-limitrace: {{role: router, port: {port}}}
          watch_imu:
            command: ["limitrace", "echo", "sensors/imu"]
            environment: {{LIMITRACE_ZENOH_CONNECT: "tcp/router:{port}", LIMITRACE_INSTANCE: a1}}
          watch_ego:
            command: ["limitrace", "echo", "state/ego"]
            environment: {{LIMITRACE_ZENOH_CONNECT: "tcp/router:{port}", LIMITRACE_INSTANCE: b2}}
        """,
    )
    proc = _launch(compose)
    settings = ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",))
    wait_listening(port, proc)  # then the fleet's identities exist: join as admin
    settings = admitted(settings, ADMIN)
    try:
        deadline = time.monotonic() + 30
        instances: set[str] = set()
        while time.monotonic() < deadline and instances != {"a1", "b2"}:
            time.sleep(0.5)
            try:
                view = observe_fleet(settings=settings, wait_s=1.0)
            except Exception:  # the router may not be up yet
                continue
            instances = {a.instance for a in view.alive if a.service == "echo"}
        assert instances == {"a1", "b2"}, "status did not see both services"
        status = subprocess.run(
            [sys.executable, "-m", "services", "status", "--connect", settings.connect[0]],
            capture_output=True,
            text=True,
            timeout=30,
        )
        said = f"status rc {status.returncode}:\n{status.stdout}\n{status.stderr}"
        assert status.returncode == 0 and "a1" in status.stdout and "b2" in status.stdout, said
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
    assert proc.returncode == 0, f"launcher rc {proc.returncode}:\n{out}"
    assert "watch_imu" in out and "watch_ego" in out and "fleet stopped" in out, out
    assert "operator token" in out, out


@pytest.mark.fleet
def test_restart_policy(tmp_path: Path) -> None:
    runs = tmp_path / "runs"  # one byte per run of the flaky service
    flaky = f"print('flaky run'); open('{runs}', 'a').write('x'); raise SystemExit(3)"
    compose = write(
        tmp_path,
        f"""
        services:
          router:
            image: eclipse/zenoh
            x-limitrace: {{role: router, port: {free_port()}}}
          flaky:
            command: ["{sys.executable}", "-c", "{flaky}"]
            restart: on-failure
          once:
            command: ["{sys.executable}", "-c", "print('ran once')"]
            restart: on-failure
        """,
    )
    proc = _launch(compose)
    try:
        # backoff 1 s, 2 s, 4 s: three runs take 7 s plus three start-ups, however slow
        # the machine; wait for the third, then a second for its exit to be logged (the
        # fourth is 8 s away)
        deadline = time.monotonic() + 40.0
        while (runs.stat().st_size if runs.exists() else 0) < 3 and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(1.0)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
    lines = out.splitlines()
    assert sum(line.endswith("| flaky run") for line in lines) >= 3
    assert out.count("exited with code 3") >= 3
    assert sum(line.endswith("| ran once") for line in lines) == 1  # exit 0: not restarted


def _all_subcommands(parser: Any, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    import argparse

    out = [prefix]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += _all_subcommands(sub, (*prefix, name))
    return out


@pytest.mark.parametrize("cmd", _all_subcommands(build_parser()), ids=" ".join)
def test_every_subcommand_has_help(cmd: tuple[str, ...], capsys: Any) -> None:
    from services.cli import main

    with pytest.raises(SystemExit) as exc:
        main([*cmd, "--help"])
    assert exc.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_the_operator_token_reaches_the_safety_monitor(repo_root: Path) -> None:
    """`limitrace up` generates the token before reading the compose file, whose
    ``${LIMITRACE_TOKEN}`` then carries it to the services (an empty one refuses every
    operator request)."""
    env = {"LIMITRACE_TOKEN": "tok-123"}
    fleet = load_compose(repo_root / "deploy" / "compose.yaml", env=env)
    spec = next(s for s in fleet.services if s.name == "safety_monitor")
    assert local_environment(spec, fleet, env)["LIMITRACE_TOKEN"] == "tok-123"


@pytest.mark.skipif(os.geteuid() != 0, reason="raising a priority again needs root")
def test_set_priority_sets_every_thread_of_a_process_and_back() -> None:
    """A swap's new instance warms up at nice 10 in the normal class and races at its slot's
    priority: SCHED_RR for the control path (services.fleet.launcher.set_priority)."""
    from services.fleet.launcher import set_priority

    code = "import threading as th, time; th.Thread(target=time.sleep, args=(5,)).start()"
    child = subprocess.Popen([sys.executable, "-c", code])
    try:
        time.sleep(0.5)

        def threads() -> set[tuple[int, int, int]]:
            """(nice, policy, real-time priority) of each thread."""
            out = set()
            for tid in os.listdir(f"/proc/{child.pid}/task"):
                raw = Path(f"/proc/{child.pid}/task/{tid}/stat").read_text()
                f = raw[raw.rindex(")") + 2 :].split()
                out.add((int(f[16]), int(f[38]), int(f[37])))
            return out

        assert len(os.listdir(f"/proc/{child.pid}/task")) == 2
        assert set_priority(child.pid, 10) and threads() == {(10, os.SCHED_OTHER, 0)}
        assert set_priority(child.pid, -5, 10) and threads() == {(-5, os.SCHED_RR, 10)}
        assert set_priority(child.pid, 0) and threads() == {(0, os.SCHED_OTHER, 0)}
    finally:
        child.kill()
        child.wait()
    assert not set_priority(child.pid, 0)  # gone


def test_compose_priorities_put_the_control_path_first(repo_root: Path, tmp_path: Path) -> None:
    fleet = load_compose(repo_root / "deploy" / "compose.yaml", env={"LIMITRACE_TOKEN": "t"})
    nice = {s.name: s.nice for s in fleet.services}
    assert nice["controller"] < 0 and nice["sim_bridge"] < 0 and nice["localizer"] < 0
    assert nice["safety_monitor"] < 0 and nice["dashboard"] > 0 and nice["planner"] == 0
    rt = {s.name: s.rt_priority for s in fleet.services}
    control_path = {"sim_bridge", "localizer", "controller", "controller_b", "safety_monitor"}
    assert {n for n, p in rt.items() if p > 0} == control_path
    assert fleet.router_rt_priority > 0  # the router carries the control path's messages
    bad = tmp_path / "compose.yaml"
    bad.write_text("services:\n  a:\n    command: [x]\n    x-limitrace: {nice: -40}\n")
    with pytest.raises(ComposeError, match="nice"):
        load_compose(bad)
    bad.write_text("services:\n  a:\n    command: [x]\n    x-limitrace: {rt_priority: 120}\n")
    with pytest.raises(ComposeError, match="rt_priority"):
        load_compose(bad)


def test_opt_in_services_start_only_when_their_variable_is_1(repo_root: Path) -> None:
    """The recorder and the Foxglove server (compose profiles ``record``, ``foxglove``) start
    under ``limitrace up`` only with LIMITRACE_RECORD=1 / LIMITRACE_FOXGLOVE=1; swap slots
    never start with the fleet."""
    from services.fleet.launcher import Launcher

    fleet = load_compose(repo_root / "deploy" / "compose.yaml", env={})
    for env, on in (
        ({}, set()),
        ({"LIMITRACE_RECORD": "1"}, {"recorder"}),
        ({"LIMITRACE_RECORD": "1", "LIMITRACE_FOXGLOVE": "1"}, {"recorder", "foxglove"}),
        ({"LIMITRACE_RECORD": "yes"}, set()),
    ):
        started = {n for n, c in Launcher(fleet, env=env).children.items() if not c.stopped}
        assert {"recorder", "foxglove"} & started == on, env
        assert not {"controller_b", "planner_b"} & started
        assert "sim_bridge" in started


def test_an_opt_in_variable_needs_a_profile(tmp_path: Path) -> None:
    body = """
        services:
          a:
            command: [limitrace, run, recorder]
            x-limitrace: {enable_env: LIMITRACE_RECORD}
    """
    with pytest.raises(ComposeError, match="needs a profile"):
        load_compose(write(tmp_path, body), env={})
