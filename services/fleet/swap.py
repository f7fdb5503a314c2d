"""Hot swap, make-before-break (DESIGN §5): the one procedure behind ``limitrace swap``, the
launcher's ``fleet/swap`` queryable and the dashboard's fleet panel.

1. The new instance runs beside the old one in standby: it computes and publishes, but every
   consumer skips its messages (:meth:`services.runtime.Node.from_active`).
2. Wait until it is healthy (``fleet/health``: ready, status ok, role standby) and producing
   (``min_messages`` on each topic its service publishes), within ``timeout_s``.
3. Nominate it on ``fleet/active/{service}`` with a newer epoch (``header.source`` the
   launcher's). The nominee becomes active and announces itself; each consumer switches on
   that announcement, so it sees the old instance's outputs up to the switch and the new
   one's after it, never both, and the new one already runs at its full rate. A nominee
   that does not take over within ``take_timeout_s`` fails the swap; the old one stays.
4. The old instance sees the newer epoch, stops announcing and retires after 0.5 s; wait
   until its liveliness token is gone (the launcher terminates it if it lingers).

If the new instance is not healthy and producing in time, nothing is announced: the old one
stays active and the reply says why. Requests are signed with the operator token
(:func:`sign_swap`), as safety requests are.
"""

from __future__ import annotations

import argparse
import os
import secrets
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import zenoh

from racing.safety import NonceMemory, check_signed, hmac_hex
from schemas import (
    PREFIX,
    TOPICS,
    ActiveInstance,
    DecodeError,
    Health,
    SwapReply,
    SwapRequest,
    decode,
    encode,
    key,
)
from services.fleet.observe import parse_alive_key
from services.runtime import add_fleet_args, env
from services.runtime.node import NOMINATION_SOURCE

__all__ = [
    "FleetWatch",
    "SwapSettings",
    "add_arguments",
    "main",
    "matches_version",
    "output_topics",
    "sign_swap",
    "swap_payload",
    "variant_of",
    "verify_swap",
]

MAX_AGE_S = 30.0  # [s] a signed swap request older than this is refused


def swap_payload(service: str, to: str, operator: str, nonce: str, wall_stamp: float) -> str:
    return f"swap|{service}|{to}|{operator}|{nonce}|{wall_stamp!r}"


def sign_swap(
    service: str, to: str, operator: str, nonce: str, wall_stamp: float, token: str
) -> str:
    """HMAC-SHA256 hex of :func:`swap_payload` keyed by the operator token."""
    return hmac_hex(swap_payload(service, to, operator, nonce, wall_stamp), token)


def verify_swap(req: SwapRequest, token: str, now: float, seen: NonceMemory) -> str:
    """'' if ``req`` is signed with ``token``, fresh at Unix time ``now`` and new (its nonce
    is then remembered in ``seen``); else why not (the checks of operator requests,
    :func:`racing.safety.check_signed`)."""
    seen.forget_before(now)
    check = check_signed(
        swap_payload(req.service, req.to, req.operator, req.nonce, req.wall_stamp),
        req.signature,
        token,
        stamp=req.wall_stamp,
        now=now,
        max_age_s=MAX_AGE_S,
        nonce=req.nonce,
        seen_nonces=seen,
        who=req.operator,
    )
    if check.verdict == "no_token":
        return "the launcher has no operator token (LIMITRACE_TOKEN)"
    if check.verdict == "bad_signature":
        return f"{check.detail} (wrong operator token?)"
    if check.verdict in ("stale", "future"):
        age = now - req.wall_stamp
        return f"request is {age:.1f} s old (more than {MAX_AGE_S:.0f} s apart from now)"
    if not check.ok:
        return check.detail
    seen.remember(req.nonce, req.wall_stamp)
    return ""


def output_topics(service: str) -> list[str]:
    """The topics ``service`` publishes (the wire contract's producer column), fleet ones out."""
    return [
        t.name
        for t in TOPICS.values()
        if t.kind == "pub" and t.producer == service and not t.name.startswith("fleet/")
    ]


def _version_part(to: str) -> str:
    """``service@version`` → ``version``; anything else as it is."""
    return to.partition("@")[2] or to


def variant_of(to: str) -> str:
    """The variant ``to`` asks for: ``osqp_mpc`` from ``osqp_mpc``, ``0.1.0+osqp_mpc`` or
    ``controller@0.1.0+osqp_mpc``."""
    v = _version_part(to)
    return v.partition("+")[2] or v


def matches_version(version: str, to: str) -> bool:
    """Whether a node's ``version`` (``0.1.0+osqp_mpc``) is what ``to`` asks for: a variant
    (``osqp_mpc``), a full version, or ``service@version``."""
    to = _version_part(to)
    return version == to or version.partition("+")[2] == to


@dataclass(frozen=True)
class SwapSettings:
    timeout_s: float = 30.0  # [s] new instance healthy and producing by then
    min_messages: int = 5  # [-] messages from it on each output topic
    retire_timeout_s: float = 10.0  # [s] old instance gone by then after the switch
    announce_repeats: int = 3  # [-] the switch is sent this often, 50 ms apart
    take_timeout_s: float = 5.0  # [s] the nominee announces itself by then, or the swap fails


@dataclass
class _Seen:
    health: dict[str, Health] = field(default_factory=dict)  # instance → latest
    outputs: dict[str, dict[str, int]] = field(  # instance → topic → count
        default_factory=lambda: defaultdict(lambda: defaultdict(int))
    )


class FleetWatch:
    """Health, active instances and output counts of one service, on a Zenoh session."""

    def __init__(self, session: zenoh.Session, service: str, car: str) -> None:
        self.session, self.service, self.car = session, service, car
        self._lock = threading.Lock()
        self._seen = _Seen()
        self.active: ActiveInstance | None = None
        self._subs = [
            session.declare_subscriber(key(f"fleet/health/{service}", car), self._on_health),
            session.declare_subscriber(key(f"fleet/active/{service}", car), self._on_active),
            *(
                session.declare_subscriber(key(t, car), self._counter(t))
                for t in output_topics(service)
            ),
        ]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()

    def _on_health(self, sample: zenoh.Sample) -> None:
        try:
            h = decode(bytes(sample.payload.to_bytes()), Health)
        except DecodeError:
            return
        with self._lock:
            self._seen.health[h.instance] = h

    def _on_active(self, sample: zenoh.Sample) -> None:
        try:
            a = decode(bytes(sample.payload.to_bytes()), ActiveInstance)
        except DecodeError:
            return
        if a.header.source == NOMINATION_SOURCE:
            return  # a swap's nomination: the active one is who announces itself
        with self._lock:
            if self.active is None or a.epoch >= self.active.epoch:
                self.active = a

    def _counter(self, topic_name: str) -> Callable[[zenoh.Sample], None]:
        message = TOPICS[topic_name].message

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                m = decode(bytes(sample.payload.to_bytes()), message)
            except DecodeError:
                return
            with self._lock:
                self._seen.outputs[m.header.instance][topic_name] += 1

        return on_sample

    # ---- queries ------------------------------------------------------------------------
    def health(self, instance: str) -> Health | None:
        with self._lock:
            return self._seen.health.get(instance)

    def instances(self) -> dict[str, Health]:
        with self._lock:
            return dict(self._seen.health)

    def produced(self, instance: str) -> dict[str, int]:
        with self._lock:
            got = self._seen.outputs.get(instance, {})
            return {t: got.get(t, 0) for t in output_topics(self.service)}

    def alive(self, instance: str, timeout: float = 1.0) -> bool:
        """Whether ``instance``'s liveliness token is still declared."""
        sel = f"{PREFIX}/{self.car}/fleet/alive/{self.service}/**"
        for reply in self.session.liveliness().get(sel, timeout=timeout):
            if reply.ok is not None:
                a = parse_alive_key(str(reply.ok.key_expr))
                if a is not None and a.instance == instance:
                    return True
        return False

    def _wait_active(self, instance: str | None, timeout: float) -> ActiveInstance | None:
        """The active instance once one (``instance``, if given) has announced itself, or
        None after ``timeout`` [s]."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                a = self.active
            if a is not None and instance in (None, a.instance):
                return a
            time.sleep(0.02)
        return None

    def wait_taken(self, instance: str, timeout: float) -> bool:
        """Whether ``instance`` announces itself active within ``timeout`` [s]."""
        return self._wait_active(instance, timeout) is not None

    def wait_active(self, timeout: float) -> ActiveInstance | None:
        return self._wait_active(None, timeout)

    def not_ready_why(self, instance: str, min_messages: int) -> str:
        """'' when ``instance`` is healthy and producing; else what is missing."""
        h = self.health(instance)
        if h is None:
            return "no health message yet"
        if not h.ready:
            return f"not ready ({h.detail or 'not producing yet'})"
        if h.status != "ok":
            return f"health status {h.status}: {h.detail}"
        short = {t: n for t, n in self.produced(instance).items() if n < min_messages}
        if short:
            parts = ", ".join(f"{t} {n}/{min_messages}" for t, n in short.items())
            return f"not producing yet ({parts})"
        return ""


def wait_healthy(
    watch: FleetWatch,
    instance: str,
    settings: SwapSettings,
    *,
    failed: Callable[[], str] = lambda: "",
) -> str:
    """Wait until ``instance`` is healthy and producing: '' or why it is not (timeout, or
    ``failed()``'s reason, e.g. the process exited)."""
    deadline = time.monotonic() + settings.timeout_s
    why = "no health message yet"
    while time.monotonic() < deadline:
        dead = failed()
        if dead:
            return dead
        why = watch.not_ready_why(instance, settings.min_messages)
        if not why:
            return ""
        time.sleep(0.05)
    return f"not healthy and producing within {settings.timeout_s:g} s: {why}"


def announce(session: zenoh.Session, new: ActiveInstance, car: str, repeats: int) -> None:
    """Publish the switch (repeated: consumers take it once, by epoch)."""
    k = key(f"fleet/active/{new.service}", car)
    payload = encode(new)
    for i in range(repeats):
        session.put(k, payload)
        if i + 1 < repeats:
            time.sleep(0.05)


def switch(
    watch: FleetWatch,
    old: ActiveInstance,
    new_instance: str,
    new_version: str,
    settings: SwapSettings,
    *,
    t0: float,
    healthy_s: float,
    terminate_old: Callable[[], None] | None = None,
    taken: Callable[[], None] | None = None,
) -> SwapReply:
    """Steps 3 and 4: nominate ``new_instance``; once it has announced itself (then
    ``taken`` is called: the old instance is no longer taken), wait for ``old`` to retire."""
    new = ActiveInstance(
        service=old.service, version=new_version, instance=new_instance, epoch=time.time()
    )
    new.header.source = NOMINATION_SOURCE
    announce(watch.session, new, watch.car, settings.announce_repeats)
    if not watch.wait_taken(new_instance, settings.take_timeout_s):
        return SwapReply(
            ok=False,
            service=old.service,
            reason=(
                f"{new_instance} did not take over within {settings.take_timeout_s:g} s; "
                f"{old.instance} ({old.version}) stays active"
            ),
            old_instance=old.instance,
            old_version=old.version,
            new_instance=new_instance,
        )
    if taken is not None:
        taken()
    deadline = time.monotonic() + settings.retire_timeout_s
    while time.monotonic() < deadline and watch.alive(old.instance, timeout=0.5):
        time.sleep(0.1)
    note = ""
    if watch.alive(old.instance, timeout=0.5):
        if terminate_old is not None:
            terminate_old()
            note = f"; the old instance did not retire within {settings.retire_timeout_s:g} s"
        else:
            note = "; the old instance is still alive (stop it by hand)"
    return SwapReply(
        ok=True,
        service=old.service,
        reason="swapped" + note,
        old_instance=old.instance,
        old_version=old.version,
        new_instance=new_instance,
        new_version=new_version,
        healthy_s=healthy_s,
        total_s=time.monotonic() - t0,
    )


def standby_of(watch: FleetWatch, to: str, exclude: Iterable[str] = ()) -> Health | None:
    """A live standby instance of the watched service at version ``to``, if any."""
    skip = set(exclude)
    for inst, h in watch.instances().items():
        if inst not in skip and h.role == "standby" and matches_version(h.version, to):
            return h
    return None


# ---- the client: `limitrace swap` ---------------------------------------------------------
def signed_request(
    service: str, to: str, token: str, *, operator: str, timeout_s: float
) -> SwapRequest:
    nonce, stamp = secrets.token_hex(8), time.time()
    return SwapRequest(
        service=service,
        to=to,
        operator=operator,
        nonce=nonce,
        wall_stamp=stamp,
        signature=sign_swap(service, to, operator, nonce, stamp, token),
        timeout_s=timeout_s,
    )


def launcher_present(session: zenoh.Session, car: str, timeout: float = 1.0) -> bool:
    sel = f"{PREFIX}/{car}/fleet/alive/launcher/**"
    return any(r.ok is not None for r in session.liveliness().get(sel, timeout=timeout))


def ask_launcher(session: zenoh.Session, req: SwapRequest, car: str) -> SwapReply:
    """Send ``req`` to the launcher's ``fleet/swap`` and wait for the outcome."""
    for reply in session.get(
        key("fleet/swap", car), payload=encode(req), timeout=req.timeout_s + 25
    ):
        if reply.ok is not None:
            return decode(bytes(reply.ok.payload.to_bytes()), SwapReply)
    return SwapReply(ok=False, service=req.service, reason="no answer from the launcher")


def swap_standby(
    session: zenoh.Session, service: str, to: str, car: str, settings: SwapSettings
) -> SwapReply:
    """The same swap where no launcher runs (docker compose): the new version is a standby
    instance someone started (the ``*_b`` compose entry); make it active, let the old retire."""
    watch = FleetWatch(session, service, car)
    try:
        old = watch.wait_active(3.0)
        if old is None:
            return SwapReply(
                ok=False, service=service, reason=f"no active instance of {service} announced"
            )
        t0 = time.monotonic()
        deadline = t0 + min(settings.timeout_s, 5.0)
        h = None
        while h is None and time.monotonic() < deadline:
            h = standby_of(watch, to, exclude=[old.instance])
            time.sleep(0.1)
        if h is None:
            slot = f"{service}_b"
            var = f"LIMITRACE_{service.upper()}_B"
            return SwapReply(
                ok=False,
                service=service,
                old_instance=old.instance,
                old_version=old.version,
                reason=f"no standby instance of {service} at {to!r}; start one with "
                f"`{var}={to} docker compose -f deploy/compose.yaml --profile swap up -d "
                f"--wait {slot}`; {old.instance} stays active",
            )
        why = wait_healthy(watch, h.instance, settings)
        if why:
            return SwapReply(
                ok=False,
                service=service,
                reason=f"{why}; {old.instance} ({old.version}) stays active",
                old_instance=old.instance,
                old_version=old.version,
                new_instance=h.instance,
                new_version=h.version,
            )
        return switch(
            watch, old, h.instance, h.version, settings, t0=t0, healthy_s=time.monotonic() - t0
        )
    finally:
        watch.close()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("service", help="the service to swap, e.g. controller or planner")
    p.add_argument(
        "--to",
        required=True,
        help="the version: a variant (osqp_mpc, no_world_model…), 0.1.0+osqp_mpc, or "
        "service@version",
    )
    p.add_argument("--timeout", type=float, default=30.0, help="[s] to be healthy and producing")
    p.add_argument(
        "--token",
        default=env.token(),
        help="the operator token (env LIMITRACE_TOKEN; `make up` prints it)",
    )
    p.add_argument("--operator", default=os.environ.get("USER", "operator"), help="who asks")
    p.add_argument("--json", action="store_true", help="print the outcome as JSON")
    add_fleet_args(p)


def main(args: argparse.Namespace) -> int:
    from services.runtime.run import zenoh_settings_from_args
    from services.runtime.zenoh_bus import zenoh_config

    from .security import ADMIN, tool_settings

    if not 0 < args.timeout <= 300:
        print("limitrace swap: --timeout must be in (0, 300] s", file=sys.stderr)
        return 2
    try:
        # admin on the operator's host; in a compose container, the swapped service's own
        # identity, which may announce fleet/active/{service}
        session = zenoh.open(zenoh_config(tool_settings(args, ADMIN, args.service)))
    except zenoh.ZError as exc:
        where = ", ".join(zenoh_settings_from_args(args).connect)
        print(f"limitrace swap: cannot join the fleet at {where}: {exc}", file=sys.stderr)
        return 1
    try:
        if launcher_present(session, args.car):
            if not args.token:
                print(
                    "limitrace swap: no operator token (--token or LIMITRACE_TOKEN)",
                    file=sys.stderr,
                )
                return 2
            req = signed_request(
                args.service, args.to, args.token, operator=args.operator, timeout_s=args.timeout
            )
            print(f"limitrace swap: asking the launcher to swap {args.service} to {args.to} …")
            reply = ask_launcher(session, req, args.car)
        else:
            print(f"limitrace swap: no launcher; looking for a standby {args.service} …")
            reply = swap_standby(
                session, args.service, args.to, args.car, SwapSettings(timeout_s=args.timeout)
            )
    finally:
        session.close()
    if args.json:
        print(reply.model_dump_json(exclude={"header"}))
    elif reply.ok:
        print(
            f"swapped {reply.service}: {reply.old_instance} ({reply.old_version}) → "
            f"{reply.new_instance} ({reply.new_version}); healthy after {reply.healthy_s:.1f} s, "
            f"done in {reply.total_s:.1f} s ({reply.reason})"
        )
    else:
        print(f"swap of {reply.service or args.service} failed: {reply.reason}", file=sys.stderr)
    return 0 if reply.ok else 1
