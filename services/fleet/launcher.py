"""``limitrace up``: run the fleet of ``deploy/compose.yaml`` as local processes (DESIGN §5).

compose.yaml is the one description of the fleet. Here, where no container
engine runs, the launcher reads it and runs the same commands as child
processes: the Zenoh router service (marked ``x-limitrace: {role: router}``) is
replaced by a router embedded in the launcher; ``tcp/<compose service>:port``
endpoints are rewritten to ``tcp/127.0.0.1:port``; every child's output lines
are prefixed with its service name; children restart per their ``restart``
policy; Ctrl-C or SIGTERM stops everything.

Services in a compose profile are not started: the ``*_b`` twins of swappable services are
the second slot a hot swap starts the new version in, and an opt-in service (the recorder,
``x-limitrace: {enable_env: LIMITRACE_RECORD}``) starts only when its variable is 1. A
swappable service names the variable that picks its variant in
``x-limitrace: {variant_env: …}``, a twin its primary in ``x-limitrace: {slot_of: …}``.
The launcher answers ``fleet/swap`` (signed requests, see :mod:`services.fleet.swap`): it
starts the new version in the free slot in standby, waits until it
is healthy and producing, switches ``fleet/active/{service}`` and lets the old one retire.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import secrets
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import IO, TYPE_CHECKING, Any

from schemas import DEFAULT_CAR
from services.runtime import env

from .compose import Fleet, ServiceSpec, local_command, local_environment, with_environment

if TYPE_CHECKING:
    from schemas import SwapReply as SwapReplyT

__all__ = ["Launcher", "set_priority"]

log = logging.getLogger("limitrace.launcher")

WARMUP_NICE = 10  # nice value of a swap's new instance until it becomes active


def _schedule(tid: int, rt_priority: int) -> None:
    """SCHED_RR at ``rt_priority`` for one thread (0: back to the normal SCHED_OTHER)."""
    if rt_priority > 0:
        os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(rt_priority))
    else:
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


def realtime_allowed() -> bool:
    """Whether the real-time class may be used here: as root, with two CPUs or more to run on.
    On one CPU a real-time control path would leave the rest of the fleet only what it does
    not use, at any clock rate; the normal class shares that CPU by weight."""
    return os.geteuid() == 0 and len(os.sched_getaffinity(0)) >= 2


def set_priority(pid: int, nice: int, rt_priority: int = 0) -> bool:
    """Set the nice value and the scheduling class of every thread of ``pid``: SCHED_RR at
    ``rt_priority`` (1–99), or the normal class for 0. Threads the process starts later
    inherit both from the thread that starts them. False where not allowed (raising a
    priority needs root or CAP_SYS_NICE) or the process is gone. Only root does this:
    elsewhere a lowered priority could not be raised again."""
    if os.geteuid() != 0:
        return False
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return False
    ok = True
    for tid in tids:
        try:
            _schedule(tid, rt_priority)
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError:
            ok = False
    return ok


@dataclass
class _Child:
    spec: ServiceSpec
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    next_start: float = 0.0
    stopped: bool = False  # stopped on purpose (or a slot not in use): no restart
    overrides: dict[str, str] = field(default_factory=dict)  # env of a swapped-in version
    once: dict[str, str] = field(default_factory=dict)  # env of the next start only (standby)
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=20))  # last output lines


class Launcher:
    """Runs a :class:`Fleet`; ``run()`` blocks until ``stop()`` or a signal."""

    def __init__(
        self,
        fleet: Fleet,
        *,
        env: Mapping[str, str] | None = None,
        embedded_router: bool = True,
        out: IO[str] | None = None,
        on_ready: Callable[[], None] | None = None,
    ) -> None:
        self.fleet = fleet
        self.base_env = dict(os.environ if env is None else env)
        self.embedded_router = embedded_router
        self.out = out or sys.stdout
        self.on_ready = on_ready
        self.children = {
            s.name: _Child(s, stopped=not s.enabled(self.base_env)) for s in fleet.services
        }  # profile entries are swap slots or opt-in services (the recorder): not started
        self._swap_lock = threading.Lock()  # one swap at a time
        self._lock = threading.RLock()  # the children, between the supervisor and a swap
        self._control: Any = None
        self._control_objs: list[Any] = []
        self._nonces: Any = None
        self._stop = threading.Event()
        # reentrant: the signal handler writes a line, and may run while the main thread is
        # inside a write
        self._out_lock = threading.RLock()
        self._router: Any = None
        self._realtime = realtime_allowed()  # the compose rt_priority applies (root, ≥ 2 CPUs)
        width = max((len(n) for n in self.children), default=6)
        self._width = max(width, len("router"))

    # ---- public -------------------------------------------------------------------------
    def run(self) -> int:
        prev = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            wants_rt = self.fleet.router_rt_priority or any(
                s.rt_priority for s in self.fleet.services
            )
            if wants_rt and os.geteuid() == 0 and not self._realtime:
                self._emit("launcher", "one CPU: the control path stays in the normal class")
            if self.embedded_router:
                self._start_router()
            for child in self.children.values():
                if not child.stopped:
                    self._spawn(child)
            # the control plane (fleet/swap) opens beside supervision, which must not wait
            threading.Thread(target=self._start_control, name="control", daemon=True).start()
            if self.on_ready:
                self.on_ready()
            while not self._stop.wait(0.2):
                self._supervise()
        finally:
            self._shutdown()
            for s, h in prev.items():
                signal.signal(s, h)
        return 0

    def stop(self) -> None:
        self._stop.set()

    def pids(self) -> dict[str, int]:
        return {n: c.proc.pid for n, c in self.children.items() if c.proc and c.proc.poll() is None}

    # ---- internals ----------------------------------------------------------------------
    def _on_signal(self, signum: int, _frame: object) -> None:
        self._stop.set()
        self._emit("launcher", f"signal {signum}: stopping the fleet")

    def _emit(self, name: str, line: str) -> None:
        with self._out_lock:
            self.out.write(f"{name:<{self._width}} | {line}\n")
            self.out.flush()

    def _start_router(self) -> None:
        import zenoh

        from services.runtime.zenoh_bus import zenoh_config

        conf = zenoh_config(self.router_settings())
        rt = self.fleet.router_rt_priority if self._realtime else 0
        if rt:
            try:  # the router's threads inherit the class of the thread that opens it
                _schedule(threading.get_native_id(), rt)
            except OSError as exc:
                self._emit("router", f"no real-time priority ({exc}); normal scheduling")
                rt = 0
        try:
            self._router = zenoh.open(conf)
        finally:
            if rt:
                _schedule(threading.get_native_id(), 0)  # the supervisor stays normal
        self._emit("router", f"embedded Zenoh router listening on {self.fleet.router_endpoint}")

    def router_settings(self) -> Any:
        """The embedded router's Zenoh settings: compose's router, with the users and the
        access control of the secrets folder (``LIMITRACE_SECRETS``; none: an open router)
        and, on a tls/ endpoint, the key pair of :func:`~.security.ensure_tls`."""
        from services.runtime.zenoh_bus import ZenohSettings

        from .security import access_control, ensure_tls, fleet_identities, users_file

        st = ZenohSettings(mode="router", listen=(self.fleet.router_endpoint,))
        folder = env.secrets_dir("", self.base_env)
        if folder:
            car = env.car(DEFAULT_CAR, self.base_env)
            acl = access_control(car, fleet_identities(self.fleet))
            st = dataclasses.replace(st, users_file=str(users_file(folder)), access_control=acl)
        if self.fleet.router_endpoint.startswith("tls/"):
            if not folder:
                raise ValueError("a tls/ router needs the secrets folder (LIMITRACE_SECRETS)")
            tls = ensure_tls(folder)
            st = dataclasses.replace(st, tls_key=str(tls.key), tls_cert=str(tls.cert))
        return st

    def _take_priority(self, pid: int, spec: ServiceSpec) -> bool:
        """``spec``'s nice value and, where allowed here, its real-time class for ``pid``."""
        return set_priority(pid, spec.nice, spec.rt_priority if self._realtime else 0)

    def _spawn(self, child: _Child) -> None:
        spec = child.spec
        once, child.once = child.once, {}
        base = {**self.base_env, **child.overrides, **once}
        if child.overrides:  # a swapped-in version: the command with its variant
            spec = with_environment(spec, base)
        cmd = local_command(spec)
        env = local_environment(spec, self.fleet, base)
        env.update(child.overrides)  # a swap's choices win over compose's environment
        env.update(once)
        try:
            child.proc = subprocess.Popen(
                cmd,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        except OSError as exc:
            self._emit(child.spec.name, f"cannot start {shlex.join(cmd)}: {exc}")
            child.proc = None
            child.next_start = time.monotonic() + self._backoff(child)
            return
        # only root sets priorities (set_priority): a failure elsewhere is the normal case
        wanted = (spec.nice or spec.rt_priority) and os.geteuid() == 0
        if wanted and not self._take_priority(child.proc.pid, spec):
            self._emit(child.spec.name, "could not set its priority; normal scheduling")
        self._emit(child.spec.name, f"started pid {child.proc.pid}: {shlex.join(spec.command)}")
        threading.Thread(target=self._pump, args=(child, child.proc), daemon=True).start()

    def _pump(self, child: _Child, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        for raw in iter(proc.stdout.readline, b""):
            line = raw.decode(errors="replace").rstrip("\n")
            child.tail.append(line)
            self._emit(child.spec.name, line)

    def _backoff(self, child: _Child) -> float:
        return min(1.0 * 2 ** min(child.restarts, 4), 10.0)

    def _supervise(self) -> None:
        with self._lock:
            self._supervise_locked()

    def _supervise_locked(self) -> None:
        now = time.monotonic()
        for child in self.children.values():
            if child.proc is not None:
                code = child.proc.poll()
                if code is None:
                    continue
                self._emit(child.spec.name, f"exited with code {code}")
                child.proc = None
                if child.stopped:  # retired by a swap, or stopped on purpose
                    continue
                policy = child.spec.restart
                if policy in ("always", "unless-stopped") or (policy == "on-failure" and code != 0):
                    child.next_start = now + self._backoff(child)
                    wait = child.next_start - now
                    self._emit(child.spec.name, f"restart ({policy}) in {wait:.0f} s")
                else:
                    child.stopped = True
            elif not child.stopped and child.spec.restart != "no" and now >= child.next_start:
                child.restarts += 1
                self._spawn(child)

    # ---- hot swap (services.fleet.swap) ---------------------------------------------------------
    def _start_control(self) -> None:
        """A client session on the router: ``fleet/swap`` and the launcher's liveliness."""
        import zenoh

        from racing.safety import NonceMemory
        from schemas import alive_key, key
        from services.fleet.swap import MAX_AGE_S
        from services.runtime.node import package_version
        from services.runtime.zenoh_bus import ZenohSettings, identity_credentials, zenoh_config

        car = env.car(DEFAULT_CAR, self.base_env)
        settings = ZenohSettings(
            connect=(self.fleet.router_endpoint,),
            credentials=identity_credentials("launcher", self.base_env),
            ca=env.zenoh_ca(self.base_env),
        )
        conf = zenoh_config(settings)
        try:
            self._control = zenoh.open(conf)
        except Exception as exc:  # no router reachable: the fleet still runs, without swaps
            self._emit("launcher", f"no control session ({exc}): swaps unavailable")
            return
        self._nonces = NonceMemory(MAX_AGE_S)
        self._car = car
        # the callback only hands the query to a thread: a swap takes seconds
        q = self._control.declare_queryable(
            key("fleet/swap", car),
            lambda query: threading.Thread(
                target=self._answer_swap, args=(query,), daemon=True
            ).start(),
        )
        self._control_objs = [
            q,
            self._control.liveliness().declare_token(
                alive_key("launcher", package_version(), secrets.token_hex(3), car)
            ),
        ]

    def _answer_swap(self, query: Any) -> None:
        from schemas import DecodeError, SwapReply, SwapRequest, decode, encode
        from services.fleet.swap import verify_swap

        try:
            try:
                req = decode(bytes(query.payload.to_bytes()) if query.payload else b"", SwapRequest)
            except DecodeError as exc:
                reply = SwapReply(ok=False, service="", reason=f"bad request: {exc}")
            else:
                why = verify_swap(req, env.token(self.base_env), time.time(), self._nonces)
                if why:
                    reply = SwapReply(ok=False, service=req.service, reason=f"refused: {why}")
                else:
                    self._emit("launcher", f"swap {req.service} → {req.to} by {req.operator}")
                    reply = self.swap(req.service, req.to, timeout_s=req.timeout_s)
            self._emit(
                "launcher",
                f"swap {reply.service}: {'ok' if reply.ok else 'failed'}, {reply.reason}",
            )
            query.reply(query.key_expr, encode(reply))
        finally:
            query.drop()

    def swap(self, service: str, to: str, *, timeout_s: float = 30.0) -> SwapReplyT:
        """Make-before-break swap of ``service`` to version ``to`` (:mod:`services.fleet.swap`)."""
        from schemas import SwapReply
        from services.fleet.swap import FleetWatch, SwapSettings, switch, variant_of, wait_healthy

        def fail(reason: str) -> SwapReply:
            return SwapReply(ok=False, service=service, reason=reason)

        if not 0.0 < timeout_s <= 300.0:
            return fail(f"timeout_s must be in (0, 300] s, got {timeout_s}")
        if self._control is None:
            return fail("the launcher has no control session")
        if not self._swap_lock.acquire(blocking=False):
            return fail("another swap is in progress")
        try:
            with self._lock:
                slots = [c for c in self.children.values() if c.spec.swaps == service]
                if not slots:
                    swappable = sorted(
                        {c.spec.swaps for c in self.children.values() if c.spec.slot_of}
                    )
                    return fail(f"{service!r} has no swap slot; swappable: {swappable}")
                free = [c for c in slots if c.proc is None]
                running = [c for c in slots if c.proc is not None]
                if not free:
                    return fail(f"every slot of {service} is running: a swap is still settling")
            settings = SwapSettings(timeout_s=timeout_s)
            watch = FleetWatch(self._control, service, self._car)
            try:
                old = watch.wait_active(3.0)
                if old is None:
                    return fail(f"no active instance of {service} announced on fleet/active")
                slot = free[0]
                variant = variant_of(to)
                instance = secrets.token_hex(3)
                t0 = time.monotonic()
                with self._lock:
                    slot.overrides = {slot.spec.variant_env: variant}
                    slot.once = {"LIMITRACE_STANDBY": "1", "LIMITRACE_INSTANCE": instance}
                    slot.stopped, slot.restarts = False, 0
                    self._spawn(slot)
                    started = slot.proc  # the supervisor may reap it and clear slot.proc
                if started is not None:
                    # the new instance warms up (imports, JIT) on the CPU the racing fleet
                    # leaves over; it takes its slot's priority (nice, real-time class)
                    # before it becomes active
                    set_priority(started.pid, WARMUP_NICE)

                def exited() -> str:
                    code = started.poll() if started is not None else -1
                    if code is None:
                        return ""
                    last = next((ln for ln in reversed(slot.tail) if ln.strip()), "")
                    return f"the new instance exited with code {code}: {last}"

                why = wait_healthy(watch, instance, settings, failed=exited)
                if why:
                    self._retire(slot)
                    return SwapReply(
                        ok=False,
                        service=service,
                        reason=f"{why}; {old.instance} ({old.version}) stays active",
                        old_instance=old.instance,
                        old_version=old.version,
                        new_instance=instance,
                    )
                h = watch.health(instance)
                version = h.version if h is not None else variant

                if started is not None:
                    self._take_priority(started.pid, slot.spec)

                def terminate_old() -> None:
                    for c in running:
                        self._retire(c)

                def demote_old() -> None:
                    # its last 0.5 s and its exit (interpreter teardown, ~0.1–0.3 s of CPU)
                    # out of the real-time class: at the same SCHED_RR priority as the
                    # control path it held a core for whole 100 ms quanta, and the new
                    # instance missed ~20 control cycles per switch
                    for c in running:
                        if c.proc is not None:
                            set_priority(c.proc.pid, WARMUP_NICE)

                reply = switch(
                    watch,
                    old,
                    instance,
                    version,
                    settings,
                    t0=t0,
                    healthy_s=time.monotonic() - t0,
                    terminate_old=terminate_old,
                    taken=demote_old,
                )
                if not reply.ok:  # the nominee did not take over: the old one stays
                    self._retire(slot)
                    return reply
                with self._lock:
                    for c in running:
                        c.stopped = True  # retired on purpose: no restart
                return reply
            finally:
                watch.close()
        finally:
            self._swap_lock.release()

    def _retire(self, child: _Child) -> None:
        """Stop ``child`` on purpose (no restart)."""
        with self._lock:
            child.stopped = True
            p = child.proc
        if p is None or p.poll() is not None:
            return
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

    def _shutdown(self) -> None:
        live = [c for c in self.children.values() if c.proc and c.proc.poll() is None]
        for c in live:
            assert c.proc is not None
            c.stopped = True
            c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        for c in live:
            assert c.proc is not None
            try:
                c.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                self._emit(c.spec.name, "did not stop within 5 s: killing")
                c.proc.kill()
                c.proc.wait()
        if self._control is not None:
            for obj in self._control_objs:
                obj.undeclare()
            self._control.close()
            self._control = None
        if self._router is not None:
            self._router.close()
            self._router = None
        self._emit("launcher", "fleet stopped")
