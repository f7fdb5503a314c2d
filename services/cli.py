"""The ``limitrace`` command line. ``limitrace SUBCOMMAND --help`` documents each one."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import secrets
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["BENCHES", "BUILTINS", "GROUPS", "SERVICES", "TOOLS", "build_parser", "main"]

# One BLAS and OpenMP thread per process, before numpy loads: every matrix here is small
# (36 × 64 at most), so a second thread only costs a handover, and the benches that run
# trials on a pool of worker processes would otherwise ask for cores² threads. The fleet's
# compose sets the same (x-env); a caller's own setting is kept.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


#: fleet services: name → module; each has ``parser()`` for its options and ``main(argv) -> int``
SERVICES: dict[str, str] = {
    "sim_bridge": "services.nodes.sim_bridge",
    "localizer": "services.nodes.localizer",
    "perception": "services.nodes.perception",
    "controller": "services.nodes.controller",
    "world_model": "services.nodes.world_model.node",
    "planner": "services.nodes.planner",
    "safety_monitor": "services.nodes.safety_monitor",
    "dashboard": "services.nodes.dashboard",
    "recorder": "services.nodes.recorder",
    "foxglove": "services.nodes.foxglove_bridge",
}


@dataclass(frozen=True)
class Tool:
    """A subcommand served by a module with ``add_arguments(parser)`` and
    ``main(args) -> int`` that imports its stack only in ``main``."""

    path: tuple[str, ...]  # ("bench", "fleet") is `limitrace bench fleet`
    module: str
    help: str
    description: str


#: subcommand groups: name → (help, description)
GROUPS: dict[str, tuple[str, str]] = {
    "schemas": ("wire-contract tools", "Wire-contract tools."),
    "train": (
        "train models (seeded, with progress bars; writes models/)",
        "Train the shipped models; each writes weights with metadata "
        "(data hash, command, metrics) that the services load by default.",
    ),
    "bench": (
        "benchmarks (each prints a table; --json PATH writes it)",
        "Benchmarks. Each prints a table and, with --json PATH, writes a flat JSON object "
        "of metric → number (units in the keys); --doc PATH writes its docs section.",
    ),
}

#: the module-backed subcommands, in the order `limitrace --help` lists them
TOOLS: tuple[Tool, ...] = (
    Tool(
        ("swap",),
        "services.fleet.swap",
        "hot-swap a service's version, make-before-break (DESIGN §5)",
        "Start the new version beside the old one in standby, wait until it is healthy and "
        "producing, switch fleet/active/SERVICE, stop the old one. With `limitrace up` the "
        "launcher does it; under docker compose the new version is the running standby *_b "
        "entry. If the new one is not healthy in time, the old one stays.",
    ),
    Tool(
        ("replay",),
        "services.recording.replay",
        "publish an MCAP recording onto the bus with its original timing",
        "Re-publish the bus channels of a recording (runs/recordings/*.mcap) on their keys at "
        "their recorded times × 1/--rate; the recording's sim/clock drives the fleet's clock. "
        "Run it into a fleet without sim_bridge. A file cut short is replayed up to its last "
        "valid record.",
    ),
    Tool(
        ("report",),
        "benchmarks.paper",
        "the paper's evaluation as one report: docs/report/index.html and index.md",
        "Fig. 3d (360 trials x ours, BC, SAC, rule, no world model), Fig. 4a-b (a flying lap "
        "near the limit, slips per corner), Fig. 4c (the spin case), Fig. 5d (lap time over "
        "tire temperature x friction) and Fig. 5e (every circuit), each by its benchmark, "
        "with the command that regenerates every figure; cached trials are reused.",
    ),
    Tool(
        ("refine",),
        "services.train.refine",
        "closed-loop refinement from a conservative identified start (S7.6, S4.4)",
        "Round 0 deploys the agent with E0 identified from the fitted tire and rho_e at "
        "--rho-start; each round then updates the world model on the deployed data, imagines "
        "D_wm, retrains the decision policy, explores the envelope in world-model rollouts "
        "(kept only where eta_lim <= 1, then checked on the car) and deploys again: 100 "
        "seeded trials and flying laps. Resumable; one folder per round; --ship puts the "
        "last round into models/.",
    ),
    Tool(
        ("record",),
        "services.train.record",
        "record world-model training data (seeded scenarios, LocalBus)",
        "Seeded scenarios with the controller on randomised racing lines; "
        "writes one .npz per episode and a manifest.json with counts and hashes.",
    ),
    Tool(
        ("train", "world-model"),
        "services.train.world_model",
        "ego dynamics, E0 and interaction from recorded episodes",
        "Record data if needed, train the ego-dynamics model (with and without its residual), "
        "derive E0, train the interaction model, evaluate on held-out episodes and write the "
        "bundle to --out.",
    ),
    Tool(
        ("train", "policy"),
        "services.train.policy",
        "the learned decision policy (SAC + CQL + BC) and the BC baseline",
        "Record D_real (the world-model planner deciding by the rule state machine with held "
        "exploration noise, seeds apart from the benchmark's), turn each episode into 1-s "
        "transitions with the documented reward, train the SAC + CQL + BC policy and the BC "
        "baseline on them and write models/policy/ with metadata.",
    ),
    Tool(
        ("train", "planner"),
        "services.train.planner",
        "the multimodal delta planner φ (transformer, best-of-K)",
        "Record planning cycles (the world-model planner on the geometric manifold with held "
        "exploration, seeds apart from the benchmark's), pair each cycle's history tokens "
        "with the path the car then drove, train φ by best-of-K supervision and write "
        "models/planner/ with held-out errors against the geometric manifold.",
    ),
    Tool(
        ("bench", "learning"),
        "benchmarks.learning",
        "training record of the shipped decision policies (curves, held-out errors)",
        "From models/policy/metadata.json: per policy the data (D_real, D_wm), held-out TD "
        "and BC errors, the critic's value of the policy against the data, the training "
        "time; --plots draws the training curves.",
    ),
    Tool(
        ("bench", "bus"),
        "benchmarks.bus",
        "Zenoh latency and throughput between two processes",
        "One-way latency p50/p99 and messages/s through the router for an ego-state "
        "message and a LiDAR scan.",
    ),
    Tool(
        ("bench", "sim-speed"),
        "benchmarks.sim_speed",
        "simulator speed on one core: physics, sensors, the sim_bridge node",
        "Yas North with the pure-pursuit baseline among 3 opponents: simulated seconds per "
        "wall second for physics alone, with the scalar sensors, with every sensor, and the "
        "whole sim_bridge node on LocalBus.",
    ),
    Tool(
        ("bench", "lap"),
        "benchmarks.lap",
        "flying laps with the controller in the loop (LocalBus)",
        "Flying laps of a circuit: sim_bridge in practice and the controller tracking the "
        "racing line from ground-truth state.",
    ),
    Tool(
        ("bench", "localization"),
        "benchmarks.localization",
        "localizer accuracy and update time on laps at the limit (LocalBus)",
        "The localizer against ground truth on laps at the limit, with the simulator's "
        "sensor noise and delays; delay sensitivity and robustness runs.",
    ),
    Tool(
        ("bench", "perception"),
        "benchmarks.perception",
        "opponent detection and tracking scores on seeded scenarios",
        "Seeded scenarios with 2-4 opponents through the LiDAR/radar pipeline and tracker: "
        "recall, precision, RMSE, ID switches, frame times.",
    ),
    Tool(
        ("bench", "world-model"),
        "benchmarks.world_model",
        "world-model accuracy on held-out episodes and rollout times (process, Zenoh, HTTP)",
        "Held-out ego-dynamics RMSE with and without the residual, interaction ADE/FDE "
        "against constant velocity, and the time of 36-candidate rollouts in-process, "
        "through wm/rollout and through HTTP.",
    ),
    Tool(
        ("bench", "scenarios"),
        "benchmarks.scenarios",
        "the S8.3 interaction benchmark: seeded scenarios with the planner in the loop",
        "Seeded 20 s scenarios on LocalBus with the planner, world model and controller in "
        "the loop; per-trial CSV (resumable), success / collision / boundary / instability "
        "rates with 95 % intervals, safe mileage, speed, overtakes.",
    ),
    Tool(
        ("bench", "circuits"),
        "benchmarks.circuits",
        "zero-shot on every shipped circuit: flying lap, scenarios, interaction ADE/FDE",
        "Per circuit (trained on Yas North only): the racing line's preparation time, a "
        "flying lap, seeded S8.3 scenarios and the interaction model's ADE/FDE on held-out "
        "episodes recorded there; resumable, with a Fig. 5e-like plot.",
    ),
    Tool(
        ("bench", "dashboard"),
        "benchmarks.dashboard",
        "the dashboard: scene redraw cost and rate, store handler time, REST latency",
        "The store, viser scene and REST API fed at race rates with a headless chromium on "
        "the page; redraw time and rate, handler times, GET latency.",
    ),
    Tool(
        ("bench", "hot-swap"),
        "benchmarks.hot_swap",
        "swap the controller and the planner while the car races: missed cycles, gaps",
        "The compose fleet through limitrace up; controller and planner swapped N times "
        "each; missed cycles, largest gaps and interleaving as the consumers take them.",
    ),
    Tool(
        ("bench", "fleet"),
        "benchmarks.fleet",
        "the whole compose fleet racing on this machine: modes, CPU, loop times, misses",
        "The compose fleet through limitrace up at the rate compose sets; safety-mode shares "
        "and reasons, CPU per service from /proc, every loop's timings from the health "
        "reports, missed control and plan cycles, speed, episodes and the real-time factor.",
    ),
    Tool(
        ("bench", "recording"),
        "benchmarks.recording",
        "ego-dynamics model trained on fleet recordings against the npz recorder",
        "Train the ego-dynamics model on MCAP recordings of the fleet and on as many seconds "
        "of npz episodes (recorded if absent), with the same settings and seed; multi-step "
        "RMSE of both on the held-out episodes, and their ratio.",
    ),
    Tool(
        ("bench", "spin"),
        "benchmarks.spin",
        "the spin case (Fig. 4c): a restart at the apex on cold tires, limit degradations",
        "A hard acceleration command at the apex of the tightest corner from safety-car pace "
        "on cold tires, with the world model's limit degradation none, Thermal-Adapt, "
        "WM-Enhanced and synergistic: spin or not, peak slip angle, corner exit.",
    ),
    Tool(
        ("bench", "conditions"),
        "benchmarks.conditions",
        "the lap-time surface over tire temperature x friction (Fig. 5d), with rho_a",
        "The racing line's minimum-time lap under E_t = rho_a(mu, T) E0 over a grid of mean "
        "tire temperatures and road frictions, against the lap the plant's own grip allows.",
    ),
    Tool(
        ("bench", "faults"),
        "benchmarks.faults",
        "fault injection on the real fleet over Zenoh: the safety reaction",
        "Sensor faults through sim/control, killed services and garbage floods on the real "
        "fleet; expected and observed safety mode, detection time, standstill.",
    ),
    Tool(
        ("bench", "mpc-osqp"),
        "benchmarks.mpc_osqp",
        "closed-loop solve times of the tracking controllers (docs/mpc_osqp.md)",
        "For each horizon H, step dt and lateral acceleration of the reference, the named "
        "controller drives the single-track model around a circuit: solve time, iterations, "
        "convergence and tracking error.",
    ),
    Tool(
        ("bench", "raceline"),
        "benchmarks.raceline",
        "the racing line on the shipped circuits: table and pictures (docs/raceline.md)",
        "Minimum-curvature racing line and speed profile of each track under a stand-in E0; "
        "one table row per track, against the TUM raceline where a track file has one.",
    ),
    Tool(
        ("bench", "envelope"),
        "benchmarks.envelope",
        "the nominal envelope E0 against the simulator plant's g-g-v envelope",
        "E0 from the vehicle's nominal model against the plant's quasi-steady g-g-v "
        "envelope: tables by speed and, with --plot, the figure.",
    ),
    Tool(
        ("bench", "ggv"),
        "benchmarks.ggv",
        "the simulator plant's quasi-steady g-g-v envelope: figure and table",
        "The plant's a_x-a_y curves by speed and its pure-direction limits (docs/simulator.md); "
        "with --manoeuvres, the open-loop manoeuvres on the plant itself.",
    ),
)

#: `limitrace bench NAME` → module
BENCHES: dict[str, str] = {t.path[1]: t.module for t in TOOLS if t.path[0] == "bench"}


def _module_main(module: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        return int(importlib.import_module(module).main(args) or 0)

    return run


def _cmd_up(args: argparse.Namespace) -> int:
    from services.fleet.compose import ComposeError, load_compose
    from services.fleet.launcher import Launcher
    from services.fleet.security import DEFAULT_SECRETS, ensure_tls, prepare_secrets
    from services.runtime import env as envvars

    # the token first: the compose file passes ${LIMITRACE_TOKEN} to the services
    env = dict(os.environ)
    if not envvars.token(env):
        env["LIMITRACE_TOKEN"] = secrets.token_urlsafe(18)
    env.setdefault("LIMITRACE_BIND", "127.0.0.1")  # HTTP and viser: loopback unless asked
    try:
        fleet = load_compose(args.compose, env=env)
    except ComposeError as exc:
        print(f"limitrace up: {exc}", file=sys.stderr)
        return 2
    port = args.router_port or int(fleet.router_endpoint.rpartition(":")[2])
    if not 0 < port < 65536:
        print(f"limitrace up: bad --router-port {args.router_port}", file=sys.stderr)
        return 2
    scheme = "tls" if envvars.tls(env) else "tcp"
    fleet = dataclasses.replace(fleet, router_endpoint=f"{scheme}/127.0.0.1:{port}")
    # one Zenoh identity per service, and the router's users and access control
    # (docs/security.md); --insecure: an open router, as a test's
    if args.insecure:
        env.pop("LIMITRACE_SECRETS", None)
        if scheme == "tls":
            print("limitrace up: LIMITRACE_TLS=1 needs the secrets: no --insecure", file=sys.stderr)
            return 2
    else:
        car = envvars.car("ego", env)
        folder = prepare_secrets(fleet, envvars.secrets_dir(str(DEFAULT_SECRETS), env), car)
        env["LIMITRACE_SECRETS"] = str(folder)
        if scheme == "tls":
            env["LIMITRACE_ZENOH_CA"] = str(ensure_tls(folder).ca)
    if args.only:
        wanted = set(args.only.split(","))
        unknown = wanted - set(fleet.names())
        if unknown:
            print(
                f"limitrace up: unknown services {sorted(unknown)}; known: {fleet.names()}",
                file=sys.stderr,
            )
            return 2
        fleet = type(fleet)(
            tuple(s for s in fleet.services if s.name in wanted or s.slot_of in wanted),
            fleet.router_endpoint,
            fleet.router_service,
        )

    def ready() -> None:
        names = ", ".join(fleet.names()) or "no services"
        print(f"limitrace: fleet up ({names}); router {fleet.router_endpoint}")
        if "dashboard" in fleet.names():
            port = envvars.dashboard_port(env)
            print(f"limitrace: dashboard  http://127.0.0.1:{port}")
        print(f"limitrace: operator token  {env['LIMITRACE_TOKEN']}")
        if env.get("LIMITRACE_SECRETS"):
            where = env["LIMITRACE_SECRETS"]
            print(f"limitrace: Zenoh identities in {where} (limitrace zenoh-config --as NAME)")
        else:
            print("limitrace: an open router: no authentication, no access control (--insecure)")
        print("limitrace: Ctrl-C stops the fleet", flush=True)

    return Launcher(fleet, env=env, embedded_router=not args.no_router, on_ready=ready).run()


def _status_cell(service: str, h: Any) -> str:
    if h is None:
        return "answers fleet/swap" if service == "launcher" else "no health"
    state = h.status if h.ready else "not ready"
    return f"standby, {state}" if h.role == "standby" else state


def _observe(command: str, args: argparse.Namespace, wait_s: float) -> Any:
    """The fleet as seen from here; None (with a one-line reason) if no router answers."""
    import zenoh

    from services.fleet.observe import observe_fleet
    from services.fleet.security import ADMIN, tool_settings
    from services.runtime.run import zenoh_settings_from_args

    # a container holds its own service's identity only
    identities = (ADMIN, args.service) if command == "health" else (ADMIN,)
    try:
        settings = tool_settings(args, *identities)
        return observe_fleet(car=args.car, settings=settings, wait_s=wait_s)
    except zenoh.ZError:
        where = ", ".join(zenoh_settings_from_args(args).connect)
        print(
            f"limitrace {command}: no Zenoh router at {where} (is the fleet up? `make up`)",
            file=sys.stderr,
        )
        return None


def _cmd_status(args: argparse.Namespace) -> int:
    from benchmarks.report import format_table

    view = _observe("status", args, args.wait)
    if view is None:
        return 1
    rows = []
    for a in view.alive:
        h = view.health_of(a)
        dropped = sum(t.dropped for t in h.topics.values()) if h else 0
        rows.append(
            [
                a.service,
                a.version,
                a.instance,
                f"{h.uptime_s:.0f}" if h else "—",
                f"{h.loop_hz:.1f}" if h else "—",
                f"{h.handler_p99_ms:.2f}" if h else "—",
                dropped if h else "—",
                _status_cell(a.service, h),
            ]
        )
    if args.json:
        print(
            json.dumps(
                [
                    dict(
                        zip(
                            [
                                "service",
                                "version",
                                "instance",
                                "uptime_s",
                                "loop_hz",
                                "handler_p99_ms",
                                "dropped",
                                "status",
                            ],
                            map(str, r),
                            strict=True,
                        )
                    )
                    for r in rows
                ],
                indent=2,
            )
        )
    elif rows:
        print(
            format_table(
                [
                    "service",
                    "version",
                    "instance",
                    "uptime s",
                    "loop Hz",
                    "p99 ms",
                    "dropped",
                    "status",
                ],
                rows,
            )
        )
    else:
        print("no live services (is the fleet up? `make up`)")
    return 0 if rows else 1


def _cmd_health(args: argparse.Namespace) -> int:
    view = _observe("health", args, args.timeout)
    if view is None:
        return 1
    ok = [
        h
        for a in view.alive
        if a.service == args.service
        if (h := view.health_of(a)) is not None and h.ready and h.status == "ok"
    ]
    if ok:
        print(f"{args.service}: healthy ({len(ok)} instance(s))")
        return 0
    print(f"{args.service}: not healthy", file=sys.stderr)
    return 1


def _cmd_run(args: argparse.Namespace) -> int:
    target = SERVICES.get(args.service)
    if target is None:
        known = ", ".join(sorted(SERVICES)) or "none yet"
        print(f"limitrace run: unknown service {args.service!r}; known: {known}", file=sys.stderr)
        return 2
    service_main: Callable[[Sequence[str]], int] = importlib.import_module(target).main
    return service_main(args.service_args)


def _cmd_foxglove(args: argparse.Namespace) -> int:
    from services.nodes.foxglove_bridge import main as serve

    return serve(args.service_args)


def _args_foxglove(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "service_args",
        nargs=argparse.REMAINDER,
        help="the server's options (`limitrace run foxglove --help`): --host, --port, fleet",
    )


def _cmd_echo(args: argparse.Namespace) -> int:
    import zenoh

    from schemas import topic
    from services.fleet.security import OBSERVER, tool_settings
    from services.nodes.echo import Echo
    from services.runtime import run_node, setup_logging

    for t in args.topics:
        try:
            topic(t)
        except KeyError as exc:
            print(f"limitrace echo: {exc.args[0]}", file=sys.stderr)
            return 2
    setup_logging(args.log_level)
    node = Echo(args.topics, count=args.count, car=args.car, instance=args.instance, seed=args.seed)
    try:
        settings = tool_settings(args, OBSERVER)
    except zenoh.ZError as exc:
        print(f"limitrace echo: cannot join the fleet: {exc}", file=sys.stderr)
        return 1
    return run_node(node, args, clock="wall", credentials=settings.credentials)


def _cmd_tracks(args: argparse.Namespace) -> int:
    from benchmarks.report import format_table
    from racing.track import TrackError, known_tracks, load_track, track_stats
    from racing.track.io import TUM_TRACKS

    names = args.track or list(known_tracks())
    rows = []
    for name in names:
        try:
            st = track_stats(load_track(name))
        except (OSError, LookupError, TrackError) as exc:
            print(f"limitrace tracks: {name}: {exc}", file=sys.stderr)
            return 2
        if name not in known_tracks():
            source = "file"
        else:
            source = "TUM racetrack-database" if name in TUM_TRACKS else "authored"
        rows.append(
            [
                name,
                source,
                f"{st.length / 1000:.3f}",
                st.corners,
                f"{st.radius_min:.1f}",
                f"{st.straight_max:.0f}",
                f"{st.width_min:.1f}–{st.width_max:.1f}",
                st.crossings,
            ]
        )
    headers = ["track", "source", "length km", "corners", "min radius m", "longest straight m"]
    print(format_table([*headers, "width m", "crossings"], rows))
    return 0


def _secrets_folder() -> str:
    from services.fleet.security import DEFAULT_SECRETS
    from services.runtime import env as envvars

    return envvars.secrets_dir(str(DEFAULT_SECRETS))


def _cmd_secrets(args: argparse.Namespace) -> int:
    from services.fleet.compose import ComposeError, load_compose
    from services.fleet.security import ensure_tls, prepare_secrets
    from services.runtime import env as envvars

    try:
        fleet = load_compose(args.compose)
    except ComposeError as exc:
        print(f"limitrace secrets: {exc}", file=sys.stderr)
        return 2
    folder = prepare_secrets(fleet, _secrets_folder(), envvars.car("ego"))
    made = sorted(p.name for p in folder.glob("zenoh_*"))
    if args.tls:
        tls = ensure_tls(folder, hosts=tuple(args.tls_host) or ("localhost", "router"))
        made += [tls.ca.name, tls.cert.name, tls.key.name]
    print(f"limitrace secrets: {folder}: {', '.join(made)}")
    return 0


def _cmd_zenoh_config(args: argparse.Namespace) -> int:
    from services.fleet.compose import ComposeError, load_compose
    from services.fleet.security import fleet_identities
    from services.runtime.zenoh_bus import ZenohSettings, config_document, credentials_file

    try:
        known = fleet_identities(load_compose(args.compose))
    except ComposeError as exc:
        print(f"limitrace zenoh-config: {exc}", file=sys.stderr)
        return 2
    if args.identity not in known:
        print(
            f"limitrace zenoh-config: no identity {args.identity!r}; known: {', '.join(known)}",
            file=sys.stderr,
        )
        return 2
    folder = _secrets_folder()
    connect = tuple(e.strip() for e in args.connect.split(",") if e.strip())
    ca = Path(folder) / "tls_ca.pem"
    settings = ZenohSettings(
        connect=connect,
        credentials=str(credentials_file(folder, args.identity)),
        ca=str(ca.resolve()) if any(e.startswith("tls/") for e in connect) else "",
    )
    try:
        conf = config_document(settings)
    except ValueError as exc:
        print(f"limitrace zenoh-config: {exc} (`make up` or `limitrace secrets` makes them)",
              file=sys.stderr)  # fmt: skip
        return 2
    print(f"// limitrace: Zenoh client configuration of {args.identity!r} (docs/security.md)")
    print(json.dumps(conf, indent=2))
    return 0


def _cmd_topics(_args: argparse.Namespace) -> int:
    from schemas.topics import readme_table

    print(readme_table())
    return 0


def _cmd_schemas_export(args: argparse.Namespace) -> int:
    import schemas

    out = Path(args.dir)
    out.mkdir(parents=True, exist_ok=True)
    index = {}
    for cls in schemas.all_messages():
        doc = schemas.json_schema(cls)
        path = out / f"{cls.SCHEMA_NAME}.json"
        path.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
        index[cls.SCHEMA_NAME] = {"version": cls.schema_id(), "file": path.name}
    topics = {
        t.name: {
            "kind": t.kind,
            "message": t.message.SCHEMA_NAME,
            "reply": t.reply.SCHEMA_NAME if t.reply else None,
        }
        for t in schemas.TOPICS.values()
    }
    (out / "index.json").write_text(
        json.dumps(
            {
                "messages": index,
                "topics": topics,
                "key_prefix": "limitrace/{car}/",
                "encoding": "msgpack; numpy arrays as ext type 1 [dtype, shape, bytes]",
            },
            indent=2,
            sort_keys=True,
        )
        + "\n"
    )
    print(f"wrote {len(index)} message schemas and index.json to {out}")
    return 0


def _args_up(p: argparse.ArgumentParser) -> None:
    from services.fleet.compose import DEFAULT_COMPOSE
    from services.runtime import env as envvars

    p.add_argument(
        "--compose",
        default=envvars.compose_file(str(DEFAULT_COMPOSE)),
        help="compose file (default deploy/compose.yaml)",
    )
    p.add_argument("--only", default="", help="comma-separated services to run (default all)")
    p.add_argument(
        "--no-router", action="store_true", help="do not embed a router (one is already running)"
    )
    p.add_argument(
        "--router-port", type=int, default=0, help="embedded router port (default: compose's)"
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="an open router: no Zenoh authentication and no access control (docs/security.md)",
    )


def _args_compose(p: argparse.ArgumentParser) -> None:
    from services.fleet.compose import DEFAULT_COMPOSE
    from services.runtime import env as envvars

    p.add_argument(
        "--compose",
        default=envvars.compose_file(str(DEFAULT_COMPOSE)),
        help="compose file (default deploy/compose.yaml)",
    )


def _args_secrets(p: argparse.ArgumentParser) -> None:
    _args_compose(p)
    p.add_argument("--tls", action="store_true", help="also a CA and the router's certificate")
    p.add_argument(
        "--tls-host",
        action="append",
        default=[],
        help="a name or address the router is reached by (repeatable; default localhost, router)",
    )


def _args_zenoh_config(p: argparse.ArgumentParser) -> None:
    _args_compose(p)
    p.add_argument("--as", dest="identity", required=True, help="identity, e.g. observer")
    p.add_argument(
        "--connect",
        default="tcp/127.0.0.1:7447",
        help="router endpoints, comma separated (tls/HOST:PORT for TLS)",
    )


def _args_status(p: argparse.ArgumentParser) -> None:
    from services.runtime import add_fleet_args

    add_fleet_args(p)
    p.add_argument("--wait", type=float, default=1.5, help="seconds to wait for answers")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _args_health(p: argparse.ArgumentParser) -> None:
    from services.runtime import add_fleet_args

    p.add_argument("service")
    p.add_argument("--timeout", type=float, default=2.5, help="seconds to wait")
    add_fleet_args(p)


def _args_run(p: argparse.ArgumentParser) -> None:
    p.add_argument("service", help="service name")
    p.add_argument("service_args", nargs=argparse.REMAINDER, help="the service's own options")


def _args_echo(p: argparse.ArgumentParser) -> None:
    from services.runtime import add_fleet_args

    p.add_argument("topics", nargs="+", help="topics, e.g. state/ego control/command")
    p.add_argument("--count", type=int, default=0, help="stop after N messages (0: never)")
    add_fleet_args(p)


def _args_tracks(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "track", nargs="*", help="shipped names or TUM-layout .csv paths (default: all shipped)"
    )


def _args_schemas_export(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="output folder")


def _no_args(_p: argparse.ArgumentParser) -> None:
    return None


@dataclass(frozen=True)
class Builtin:
    """A subcommand served by a function of this module."""

    path: tuple[str, ...]
    run: Callable[[argparse.Namespace], int]
    arguments: Callable[[argparse.ArgumentParser], None]
    help: str
    description: str


#: the subcommands served here, in the order `limitrace --help` lists them (before TOOLS)
BUILTINS: tuple[Builtin, ...] = (
    Builtin(
        ("up",),
        _cmd_up,
        _args_up,
        "run the fleet of deploy/compose.yaml as local processes",
        "Run every service of the compose file as a local process, "
        "with an embedded Zenoh router; Ctrl-C stops them all.",
    ),
    Builtin(
        ("status",),
        _cmd_status,
        _args_status,
        "list live services, versions and health",
        "List the services alive in the fleet (liveliness tokens) "
        "with their latest health. Exit code 1 if none is alive.",
    ),
    Builtin(
        ("health",),
        _cmd_health,
        _args_health,
        "exit 0 if SERVICE reports healthy (compose healthcheck)",
        "Wait for a health message of SERVICE; exit 0 if one "
        "instance is ready and ok, 1 otherwise.",
    ),
    Builtin(
        ("run",),
        _cmd_run,
        _args_run,
        "run one fleet service in the foreground",
        "Run one service; options after the name go to the service (`limitrace run NAME --help`).",
    ),
    Builtin(
        ("echo",),
        _cmd_echo,
        _args_echo,
        "print messages of topics as they arrive",
        "Subscribe to topics (relative keys such as state/ego) and "
        "print one line per valid message.",
    ),
    Builtin(
        ("foxglove",),
        _cmd_foxglove,
        _args_foxglove,
        "the live fleet over the Foxglove WebSocket protocol (port 8765)",
        "Serve the fleet's views (track, cars, candidates by score, trajectory, LiDAR, safety "
        "mode, envelope) in Foxglove's schemas on ws://127.0.0.1:8765 for the Foxglove app; "
        "the same as `limitrace run foxglove`.",
    ),
    Builtin(
        ("secrets",),
        _cmd_secrets,
        _args_secrets,
        "generate the fleet's Zenoh identities and router configuration",
        "Write one Zenoh user per service and tool, the router's users and its access control "
        "(from the topic table) into deploy/secrets (LIMITRACE_SECRETS), keeping existing "
        "passwords; `limitrace up` does it too. With --tls, a CA and the router's certificate. "
        "docs/security.md.",
    ),
    Builtin(
        ("zenoh-config",),
        _cmd_zenoh_config,
        _args_zenoh_config,
        "print a Zenoh client configuration (JSON5) for one identity",
        "A client configuration with the credentials of one identity (observer: read only; "
        "admin: everything), for any Zenoh client to join the fleet: zenoh.Config.from_file, "
        "or z_sub -c FILE.",
    ),
    Builtin(
        ("topics",),
        _cmd_topics,
        _no_args,
        "print the wire contract's topic table",
        "Print every key expression with its message type.",
    ),
    Builtin(
        ("tracks",),
        _cmd_tracks,
        _args_tracks,
        "list the circuits: length, corners, minimum radius",
        "The shipped circuits (authored and TUM racetrack-database) or the given files: lap "
        "length, corners (R ≤ 400 m turning ≥ 10°, docs/tracks.md), minimum radius, longest "
        "straight, widths, centerline crossings (a bridge).",
    ),
    Builtin(
        ("schemas", "export"),
        _cmd_schemas_export,
        _args_schemas_export,
        "write JSON Schema of every message to DIR",
        "Write one JSON Schema file per message and an index.json "
        "with topics, for clients in other languages.",
    ),
)


def _tool_arguments(module: str) -> Callable[[argparse.ArgumentParser], None]:
    def arguments(p: argparse.ArgumentParser) -> None:
        importlib.import_module(module).add_arguments(p)

    return arguments


def build_parser() -> argparse.ArgumentParser:
    """The whole command line, from :data:`BUILTINS`, :data:`TOOLS` and :data:`GROUPS`."""
    p = argparse.ArgumentParser(
        prog="limitrace",
        description="limitrace: a world-model-centric autonomous racing agent as a Zenoh fleet.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    groups: dict[str, Any] = {}
    rows: list[tuple[tuple[str, ...], Any, Any, str, str]] = [
        (b.path, b.run, b.arguments, b.help, b.description) for b in BUILTINS
    ]
    rows += [
        (t.path, _module_main(t.module), _tool_arguments(t.module), t.help, t.description)
        for t in TOOLS
    ]
    for path, run, arguments, help_text, description in rows:
        parent = sub
        if len(path) == 2:
            group = path[0]
            if group not in groups:
                g_help, g_description = GROUPS[group]
                gp = sub.add_parser(group, help=g_help, description=g_description)
                groups[group] = gp.add_subparsers(
                    dest=f"{group}_command",
                    required=True,
                    metavar="ACTION" if group == "schemas" else "NAME",
                )
            parent = groups[group]
        cp = parent.add_parser(path[-1], help=help_text, description=description)
        arguments(cp)
        cp.set_defaults(func=run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
