"""The compose file as the one description of the fleet (DESIGN §5): its services with their
commands, environments, restart policies, dependencies and the ``x-limitrace`` extensions
(swap slots, nice, real-time priority), and how a compose service runs as a local process.

``limitrace up`` (:mod:`.launcher`) runs what this reads; so do the harness's process
fleets (:mod:`services.harness.processes`) and the tests that keep compose and the
launcher in step.
"""

from __future__ import annotations

import os
import re
import shlex
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "DEFAULT_COMPOSE",
    "ComposeError",
    "Fleet",
    "ServiceSpec",
    "load_compose",
    "local_command",
    "local_environment",
    "with_environment",
]

REPO = Path(__file__).resolve().parents[2]
DEFAULT_COMPOSE = REPO / "deploy" / "compose.yaml"

RESTART_POLICIES = ("no", "always", "on-failure", "unless-stopped")
_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::?-([^}]*))?\}")


class ComposeError(ValueError):
    """compose.yaml says something the launcher cannot run."""


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    command: tuple[str, ...]
    environment: Mapping[str, str] = field(default_factory=dict)
    restart: str = "no"
    depends_on: tuple[str, ...] = ()
    healthcheck: tuple[str, ...] = ()
    profiles: tuple[str, ...] = ()
    raw_command: tuple[str, ...] = ()  # before ${VAR} interpolation (a swap re-interpolates)
    slot_of: str = ""  # the swappable service this is the second slot of
    variant_env: str = ""  # the variable in the command that picks the variant
    nice: int = 0  # CPU priority (x-limitrace: {nice: N}): the control path before the rest
    rt_priority: int = 0  # x-limitrace: {rt_priority: N}: SCHED_RR at N (1–99); 0: none
    #: x-limitrace: {enable_env: VAR}: a profile service that ``limitrace up`` starts when
    #: VAR=1 (the recorder), where compose starts it with its ``--profile``
    enable_env: str = ""

    def enabled(self, env: Mapping[str, str]) -> bool:
        """Whether ``limitrace up`` starts this service: one in no profile always, one in a
        profile only when its ``enable_env`` is 1 (swap slots: never at start)."""
        return not self.profiles or bool(self.enable_env and env.get(self.enable_env) == "1")

    @property
    def swaps(self) -> str:
        """The service this entry runs (itself, or the one it is a slot of)."""
        return self.slot_of or self.name


@dataclass(frozen=True)
class Fleet:
    services: tuple[ServiceSpec, ...]  # in start order (dependencies first)
    router_endpoint: str  # where the embedded router listens, e.g. tcp/127.0.0.1:7447
    router_service: str  # the compose service the embedded router replaces
    router_rt_priority: int = 0  # the embedded router's threads: SCHED_RR at this priority

    def names(self) -> list[str]:
        return [s.name for s in self.services]

    def spec(self, name: str) -> ServiceSpec:
        """The service ``name``; ComposeError with the known names if there is none."""
        for s in self.services:
            if s.name == name:
                return s
        raise ComposeError(f"no service {name!r} in the compose file; known: {self.names()}")


def _interpolate(value: str, env: Mapping[str, str]) -> str:
    def sub(m: re.Match[str]) -> str:
        name, default = m.group(1), m.group(2)
        return env.get(name) or (default if default is not None else "")

    return _VAR.sub(sub, value)


def _split_command(raw: Any, where: str) -> tuple[str, ...]:
    """A compose command as its words, before ``${VAR}`` interpolation."""
    if isinstance(raw, str):
        return tuple(shlex.split(raw))
    if isinstance(raw, list) and all(isinstance(p, str | int | float) for p in raw):
        return tuple(str(p) for p in raw)
    raise ComposeError(f"{where}: command must be a string or a list of strings")


def _as_command(raw: Any, where: str, env: Mapping[str, str]) -> tuple[str, ...]:
    return tuple(_interpolate(p, env) for p in _split_command(raw, where))


def _as_env(raw: Any, where: str, env: Mapping[str, str]) -> dict[str, str]:
    if raw is None:
        return {}
    if isinstance(raw, list):
        out = {}
        for item in raw:
            k, sep, v = str(item).partition("=")
            if not sep:
                raise ComposeError(f"{where}: environment entry {item!r} is not KEY=VALUE")
            out[k] = _interpolate(v, env)
        return out
    if isinstance(raw, dict):
        return {str(k): _interpolate(str(v), env) for k, v in raw.items()}
    raise ComposeError(f"{where}: environment must be a map or a list")


def _as_nice(raw: Any, where: str) -> int:
    if isinstance(raw, bool) or not isinstance(raw, int) or not -20 <= raw <= 19:
        raise ComposeError(
            f"{where}: x-limitrace nice must be an integer in [-20, 19], got {raw!r}"
        )
    return raw


def _as_rt(raw: Any, where: str) -> int:
    if isinstance(raw, bool) or not isinstance(raw, int) or not 0 <= raw <= 99:
        raise ComposeError(
            f"{where}: x-limitrace rt_priority must be an integer in [0, 99], got {raw!r}"
        )
    return raw


def _order(specs: dict[str, ServiceSpec]) -> list[ServiceSpec]:
    done: list[str] = []
    visiting: set[str] = set()

    def visit(name: str, chain: tuple[str, ...]) -> None:
        if name in done:
            return
        if name in visiting:
            raise ComposeError(f"dependency cycle: {' -> '.join((*chain, name))}")
        visiting.add(name)
        for dep in specs[name].depends_on:
            if dep in specs:
                visit(dep, (*chain, name))
        visiting.discard(name)
        done.append(name)

    for n in specs:
        visit(n, ())
    return [specs[n] for n in done]


def load_compose(path: str | Path, env: Mapping[str, str] | None = None) -> Fleet:
    """Parse a compose file into the fleet the launcher runs.

    Raises :class:`ComposeError` with the offending service named when a service
    has no command, an unknown restart policy, or depends on an unknown service.
    """
    env = dict(os.environ if env is None else env)
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ComposeError(f"cannot read {path}: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("services"), dict):
        raise ComposeError(f"{path}: no 'services' map")
    router_service, router_endpoint, router_rt = "", "tcp/127.0.0.1:7447", 0
    specs: dict[str, ServiceSpec] = {}
    for name, body in doc["services"].items():
        where = f"{path.name}: service {name!r}"
        if not isinstance(body, dict):
            raise ComposeError(f"{where}: must be a map")
        ext = body.get("x-limitrace") or {}
        if ext.get("role") == "router":
            router_service = name
            port = int(ext.get("port", 7447))
            router_endpoint = f"tcp/127.0.0.1:{port}"
            router_rt = _as_rt(ext.get("rt_priority", 0), where)
            continue
        if "command" not in body:
            raise ComposeError(f"{where}: has no command")
        raw_restart = body.get("restart", "no")
        restart = "no" if raw_restart is False else str(raw_restart)  # YAML 1.1 reads no as False
        if restart not in RESTART_POLICIES:
            raise ComposeError(f"{where}: restart {restart!r} is not one of {RESTART_POLICIES}")
        deps = body.get("depends_on") or ()
        deps = tuple(deps.keys() if isinstance(deps, dict) else deps)
        hc = body.get("healthcheck") or {}
        test = hc.get("test", ()) if isinstance(hc, dict) else ()
        if isinstance(test, list) and test and test[0] in ("CMD", "CMD-SHELL"):
            test = test[1:] if test[0] == "CMD" else shlex.split(test[1])
        specs[name] = ServiceSpec(
            name=name,
            command=_as_command(body["command"], where, env),
            environment=_as_env(body.get("environment"), where, env),
            restart=restart,
            depends_on=deps,
            healthcheck=tuple(str(t) for t in test),
            profiles=tuple(body.get("profiles") or ()),
            raw_command=_split_command(body["command"], where),
            slot_of=str(ext.get("slot_of", "")),
            variant_env=str(ext.get("variant_env", "")),
            nice=_as_nice(ext.get("nice", 0), where),
            rt_priority=_as_rt(ext.get("rt_priority", 0), where),
            enable_env=str(ext.get("enable_env", "")),
        )
    known = set(specs) | ({router_service} if router_service else set())
    for s in specs.values():
        if s.enable_env and not s.profiles:
            raise ComposeError(
                f"service {s.name!r}: enable_env {s.enable_env!r} needs a profile (a service "
                "in no profile always runs)"
            )
        if s.slot_of and (
            s.slot_of not in specs or not specs[s.slot_of].variant_env or not s.variant_env
        ):
            raise ComposeError(
                f"service {s.name!r}: a swap slot needs its own variant_env and a slot_of "
                f"that names a service with one ({s.slot_of!r})"
            )
        for dep in s.depends_on:
            if dep not in known:
                raise ComposeError(f"service {s.name!r} depends on unknown service {dep!r}")
    return Fleet(tuple(_order(specs)), router_endpoint, router_service, router_rt)


def with_environment(spec: ServiceSpec, env: Mapping[str, str]) -> ServiceSpec:
    """``spec`` with its command's ``${VAR}`` read again from ``env`` (a swap's variant)."""
    return replace(spec, command=_as_command(list(spec.raw_command), spec.name, env))


def local_command(spec: ServiceSpec) -> list[str]:
    """The command as a local process: ``limitrace …`` runs this interpreter's CLI."""
    cmd = list(spec.command)
    if cmd and cmd[0] == "limitrace":
        return [sys.executable, "-m", "services", *cmd[1:]]
    return cmd


def local_environment(spec: ServiceSpec, fleet: Fleet, base: Mapping[str, str]) -> dict[str, str]:
    """The child's environment: compose's, with compose hostnames rewritten to loopback (on
    the router's scheme, tcp/ or tls/), and compose's ``/run/secrets`` the launcher's
    secrets folder (``base``'s ``LIMITRACE_SECRETS``; without one, no authentication)."""
    env = dict(base)
    names = {s.name for s in fleet.services} | {fleet.router_service}
    host = re.compile(r"(tcp|udp)/(" + "|".join(re.escape(n) for n in names if n) + r"):(\d+)")
    router_port = fleet.router_endpoint.rpartition(":")[2]

    def local(m: re.Match[str]) -> str:  # the router listens where the launcher put it
        port = router_port if m.group(2) == fleet.router_service else m.group(3)
        return f"{m.group(1)}/127.0.0.1:{port}"

    scheme = fleet.router_endpoint.partition("/")[0]  # tls/ when the router listens on TLS
    local_secrets = base.get("LIMITRACE_SECRETS", "")
    env.pop("LIMITRACE_ZENOH_CREDENTIALS", None)  # each child joins as its own identity
    for k, v in spec.environment.items():
        if k == "LIMITRACE_SECRETS":  # compose's secrets are the launcher's folder here
            if local_secrets:
                env[k] = local_secrets
            else:
                env.pop(k, None)  # no folder: a fleet without authentication (tests)
            continue
        env[k] = host.sub(local, v)
        if k == "LIMITRACE_ZENOH_CONNECT" and scheme != "tcp":
            env[k] = env[k].replace("tcp/127.0.0.1:", f"{scheme}/127.0.0.1:")
    env.setdefault("LIMITRACE_ZENOH_CONNECT", fleet.router_endpoint)
    env["PYTHONUNBUFFERED"] = "1"
    return env
