"""The ``LIMITRACE_*`` environment: every variable a limitrace process reads is named and
read here, and only here.

Compose's own variables (``LIMITRACE_SIM_RATE``, ``LIMITRACE_CONTROLLER``, …) are read by
compose's interpolation, not by Python, and appear in :data:`COMPOSE`. ``LIMITRACE_CACHE``
is read by :mod:`racing.planning` (an algorithm package cannot import this one), and is
listed here so that this module stays the one index.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

__all__ = [
    "COMPOSE",
    "VARIABLES",
    "car",
    "compose_file",
    "dashboard_port",
    "instance",
    "log_level",
    "read",
    "secrets_dir",
    "standby",
    "tls",
    "token",
    "zenoh_ca",
    "zenoh_credentials",
    "zenoh_endpoints",
    "zenoh_mode",
]

#: variable → what it sets, for everything Python reads
VARIABLES: dict[str, str] = {
    "LIMITRACE_TOKEN": "the operator token: signs safety requests and swaps",
    "LIMITRACE_CAR": "the car's name in every key (limitrace/{car}/…)",
    "LIMITRACE_INSTANCE": "a process's instance id (default: random)",
    "LIMITRACE_STANDBY": "start as a standby instance (1, true)",
    "LIMITRACE_LOG_LEVEL": "logging level (INFO)",
    "LIMITRACE_COMPOSE": "the compose file `limitrace up` runs",
    "LIMITRACE_DASHBOARD_PORT": "the dashboard's HTTP port (8080)",
    "LIMITRACE_ZENOH_CONNECT": "Zenoh endpoints to connect to, comma separated",
    "LIMITRACE_ZENOH_LISTEN": "Zenoh endpoints to listen on, comma separated",
    "LIMITRACE_ZENOH_MODE": "Zenoh mode: client, peer or router",
    "LIMITRACE_ZENOH_CREDENTIALS": "file holding this process's Zenoh `user:password` "
    "(docs/security.md); `limitrace up` and compose set it per service",
    "LIMITRACE_ZENOH_CA": "the CA certificate that signs the router's TLS certificate "
    "(tls/ endpoints)",
    "LIMITRACE_TLS": "1: `limitrace up` links every process to the router over TLS",
    "LIMITRACE_SECRETS": "the folder of the fleet's generated secrets (deploy/secrets)",
    "LIMITRACE_CACHE": "limitrace's cache root (racing lines), read by racing.planning",
}

#: variables that only compose interpolates into commands
COMPOSE: dict[str, str] = {
    "LIMITRACE_SIM_RATE": "the simulated clock's rate, or auto",
    "LIMITRACE_TRACK": "the circuit sim_bridge loads",
    "LIMITRACE_CONTROLLER": "the controller variant (cilqr, osqp_mpc)",
    "LIMITRACE_CONTROLLER_B": "the controller's swap slot's variant",
    "LIMITRACE_PLANNER": "the planner variant (world_model_rule by default; world_model, "
    "no_world_model, rule, bc, sac)",
    "LIMITRACE_PLANNER_B": "the planner's swap slot's variant",
    "LIMITRACE_TAG": "the image tag",
    "LIMITRACE_BIND": "the address HTTP, viser and Foxglove bind to (compose: 0.0.0.0 in the "
    "container; `limitrace up`: 127.0.0.1)",
}


def read(name: str, default: str = "", env: Mapping[str, str] | None = None) -> str:
    """``name`` from ``env`` (default: the process's environment); KeyError for a name
    that is not one of :data:`VARIABLES`, so a misspelt variable fails loudly."""
    if name not in VARIABLES:
        raise KeyError(f"{name} is not a limitrace variable; known: {sorted(VARIABLES)}")
    return (os.environ if env is None else env).get(name, default)


def token(env: Mapping[str, str] | None = None) -> str:
    return read("LIMITRACE_TOKEN", "", env)


def car(default: str, env: Mapping[str, str] | None = None) -> str:
    return read("LIMITRACE_CAR", default, env)


def instance(env: Mapping[str, str] | None = None) -> str | None:
    return read("LIMITRACE_INSTANCE", "", env) or None


def standby(env: Mapping[str, str] | None = None) -> bool:
    return read("LIMITRACE_STANDBY", "", env).strip().lower() not in ("", "0", "false", "no")


def log_level(env: Mapping[str, str] | None = None) -> str:
    return read("LIMITRACE_LOG_LEVEL", "INFO", env)


def compose_file(default: str, env: Mapping[str, str] | None = None) -> str:
    return read("LIMITRACE_COMPOSE", default, env)


def dashboard_port(env: Mapping[str, str] | None = None) -> str:
    return read("LIMITRACE_DASHBOARD_PORT", "8080", env)


def zenoh_endpoints(which: str, env: Mapping[str, str] | None = None) -> tuple[str, ...]:
    """``which`` is ``connect`` or ``listen``: the comma-separated endpoints, () if unset."""
    if which not in ("connect", "listen"):
        raise ValueError(f"which must be connect or listen, got {which!r}")
    raw = read(f"LIMITRACE_ZENOH_{which.upper()}", "", env)
    return tuple(e.strip() for e in raw.split(",") if e.strip())


def zenoh_mode(default: str, env: Mapping[str, str] | None = None) -> str:
    return read("LIMITRACE_ZENOH_MODE", default, env)


def zenoh_credentials(env: Mapping[str, str] | None = None) -> str:
    return read("LIMITRACE_ZENOH_CREDENTIALS", "", env)


def zenoh_ca(env: Mapping[str, str] | None = None) -> str:
    return read("LIMITRACE_ZENOH_CA", "", env)


def tls(env: Mapping[str, str] | None = None) -> bool:
    return read("LIMITRACE_TLS", "", env).strip().lower() in ("1", "true", "yes")


def secrets_dir(default: str, env: Mapping[str, str] | None = None) -> str:
    return read("LIMITRACE_SECRETS", default, env)
