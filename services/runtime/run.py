"""Running one node as a fleet process: common options, logging, signals."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import threading
from typing import Literal

from schemas import DEFAULT_CAR

from . import env
from .node import Node
from .zenoh_bus import ZenohBus, ZenohSettings, identity_credentials, ingress_limits

__all__ = ["add_fleet_args", "run_node", "setup_logging", "stop_on_signals"]

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def add_fleet_args(parser: argparse.ArgumentParser) -> None:
    """Options every fleet process takes (defaults from the environment)."""
    g = parser.add_argument_group("fleet")
    g.add_argument("--car", default=env.car(DEFAULT_CAR), help="car name in keys")
    g.add_argument(
        "--connect",
        default=None,
        help="Zenoh endpoints, comma separated (env LIMITRACE_ZENOH_CONNECT; "
        "default tcp/127.0.0.1:7447)",
    )
    g.add_argument(
        "--zenoh-mode", default=None, choices=["client", "peer"], help="Zenoh mode (default client)"
    )
    g.add_argument(
        "--instance",
        default=env.instance(),
        help="instance id (default: random)",
    )
    g.add_argument("--seed", type=int, default=0, help="seed of the node's random generator")
    g.add_argument(
        "--standby",
        action=argparse.BooleanOptionalAction,
        default=env.standby(),
        help="start as a standby instance: produce, but consumers ignore it until a swap "
        "makes it active (env LIMITRACE_STANDBY; DESIGN §5)",
    )
    g.add_argument("--log-level", default=env.log_level(), help="logging level")


def setup_logging(level: str) -> None:
    logging.basicConfig(level=level.upper(), format=LOG_FORMAT)


def zenoh_settings_from_args(
    args: argparse.Namespace, *, identity: str = "", credentials: str | None = None
) -> ZenohSettings:
    """The Zenoh session settings from the fleet options (:func:`add_fleet_args`), joining
    as ``identity`` (its credentials file, :func:`identity_credentials`) or with the
    ``credentials`` file given ("" for none)."""
    connect = tuple(e.strip() for e in (args.connect or "").split(",") if e.strip())
    settings = ZenohSettings.from_env(connect=connect, mode=args.zenoh_mode)
    if credentials is None and identity:
        credentials = identity_credentials(identity)
    return (
        settings if credentials is None else dataclasses.replace(settings, credentials=credentials)
    )


def stop_on_signals(bus: ZenohBus, log: logging.Logger) -> threading.Event:
    """An event that SIGTERM and SIGINT set, waking ``bus``'s executor to see it."""
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()
        bus.wake()  # before anything that takes time (ZenohBus.wake says why)
        log.info("signal %d: stopping", signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    return stop


def run_node(
    node: Node,
    args: argparse.Namespace,
    *,
    clock: Literal["sim", "wall"] = "sim",
    rate: float = 1.0,
    credentials: str | None = None,
) -> int:
    """Host ``node`` on a ZenohBus until SIGTERM or SIGINT; returns the exit code. It joins
    as the identity of its name (:func:`zenoh_settings_from_args`), or with ``credentials``
    (a tool's)."""
    node.standby = bool(getattr(args, "standby", False))
    bus = ZenohBus(
        zenoh_settings_from_args(args, identity=node.name, credentials=credentials),
        clock=clock,
        rate=rate,
        max_hz=ingress_limits(node),
    )
    stop = stop_on_signals(bus, logging.getLogger(node.name))
    try:
        bus.run(node, stop)
    finally:
        bus.close()
    return 0
