"""Where sweeps run: a local process pool, or a Ray cluster (``--engine ray``).

A sweep is one function over many argument tuples (seeded trials, rollouts, evaluations),
whose results come back in the order of the arguments. Two engines run it:

* ``local`` (the default): a :class:`~concurrent.futures.ProcessPoolExecutor` of
  ``workers`` processes on this machine;
* ``ray``: tasks on a Ray cluster (the optional extra ``limitrace[cluster]``). With no
  ``address`` it starts a local Ray of ``workers`` CPUs; with ``address`` (``HOST:PORT`` of
  a running head) it joins that cluster and ships this checkout (code, ``models/``, the
  circuits) to its nodes as Ray's content-addressed working directory.

Every node computes the same thing: each job carries the :class:`Content` digest of what
it reads, a SHA-256 over the circuit's file and every file under ``models/``, and a worker
recomputes the digest of what it would load before it runs the job. A node whose circuit or
weights differ from the driver's (a stale checkout, weights retrained mid-sweep) refuses
the job with :class:`ContentMismatchError` instead of returning another model's result.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar

__all__ = [
    "ENGINES",
    "Content",
    "ContentMismatchError",
    "EngineSettings",
    "content_of",
    "engine_of",
    "run_jobs",
]

T = TypeVar("T")
ENGINES = ("local", "ray")
ROOT = Path(__file__).resolve().parents[2]  # the checkout: models/ lives here
#: what a shipped checkout leaves behind when Ray copies it to a cluster's nodes
RAY_EXCLUDES = [".venv", ".git", "runs", "data", "deploy/secrets", "**/__pycache__", "*.egg-info"]


class ContentMismatchError(RuntimeError):
    """A worker's circuit or weights are not the driver's."""


@dataclass(frozen=True)
class EngineSettings:
    """Where a sweep's jobs run."""

    engine: Literal["local", "ray"] = "local"  # local process pool | Ray cluster
    workers: int = 2  # processes (local), CPUs of a local Ray
    address: str = ""  # Ray head HOST:PORT ("": a local Ray of `workers` CPUs)

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ValueError(f"engine must be one of {', '.join(ENGINES)}, not {self.engine!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, not {self.workers}")
        if self.address and self.engine != "ray":
            raise ValueError("--address names a Ray cluster: it needs --engine ray")


def engine_of(settings: Any) -> EngineSettings:
    """The engine a command's settings name: their ``engine``, ``workers`` and ``address``
    fields (the options ``--engine``, ``--workers``, ``--address``)."""
    return EngineSettings(
        engine=getattr(settings, "engine", "local"),
        workers=getattr(settings, "workers", 2),
        address=getattr(settings, "address", ""),
    )


@dataclass(frozen=True)
class Content:
    """What a job reads, by content: file (relative to the checkout) → SHA-256."""

    files: tuple[tuple[str, str], ...]

    @property
    def digest(self) -> str:
        """One SHA-256 over the manifest (names and contents)."""
        return hashlib.sha256(json.dumps(self.files).encode()).hexdigest()

    def diff(self, other: Content) -> list[str]:
        """The files whose content (or presence) differs between the two manifests."""
        a, b = dict(self.files), dict(other.files)
        return sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def content_of(track: str, *, models: str | os.PathLike[str] = "", root: Path = ROOT) -> Content:
    """The :class:`Content` of a job on ``track`` (a shipped circuit's name or a file):
    the circuit's file, every file under ``root/models`` (the shipped weights) and, where a
    job names another world-model bundle, every file of that ``models`` folder. Paths
    inside ``root`` are named relative to it, others absolute."""
    from racing.track import known_tracks, track_path

    track_file = track_path(track) if track in known_tracks() else Path(track)
    if models and not Path(models).is_dir():
        raise FileNotFoundError(f"{models}: no such world-model bundle")
    paths = [track_file.resolve()]
    for folder in (root / "models", *([Path(models)] if models else [])):
        if folder.is_dir():
            paths += sorted(p.resolve() for p in folder.rglob("*") if p.is_file())
    files = []
    for p in paths:
        if not p.is_file():
            raise FileNotFoundError(f"{p}: a job's input is missing")
        try:
            name = str(p.relative_to(root.resolve()))
        except ValueError:
            name = str(p)
        files.append((name, _sha256(p)))
    return Content(tuple(files))


def _checked(
    fn: Callable[..., T], args: tuple[Any, ...], expected: Content, track: str, models: str
) -> T:
    """Run ``fn(*args)`` once this worker's own inputs are the driver's."""
    here = content_of(track, models=models, root=Path(__file__).resolve().parents[2])
    if here.digest != expected.digest:
        raise ContentMismatchError(
            f"this worker ({os.uname().nodename}) would load other inputs than the driver: "
            f"{', '.join(here.diff(expected)[:5])} differ; run the same checkout and models "
            "on every node"
        )
    return fn(*args)


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise SystemExit(
            "--engine ray needs Ray: pip install -e '.[cluster]' (the optional extra)"
        ) from None
    return ray


def _ray_start(st: EngineSettings) -> tuple[Any, bool]:
    """The ``ray`` module, initialised for ``st``, and whether this call started it."""
    ray = _ray()
    if ray.is_initialized():
        return ray, False
    common: dict[str, Any] = {"logging_level": "ERROR", "log_to_driver": False}
    if st.address:
        ray.init(
            address=st.address,
            runtime_env={"working_dir": str(ROOT), "excludes": RAY_EXCLUDES},
            **common,
        )
    else:
        ray.init(num_cpus=st.workers, include_dashboard=False, **common)
    return ray, True


def run_jobs(
    fn: Callable[..., T],
    jobs: Sequence[tuple[Any, ...]],
    settings: EngineSettings,
    *,
    track: str,
    models: str = "",
) -> Iterator[T]:
    """``fn(*job)`` for every job, on the engine of ``settings``; results in job order.

    ``fn`` must be a module-level function (it travels to the workers by reference), the
    jobs picklable. ``track`` and ``models`` name what the jobs read (:func:`content_of`);
    every worker checks that it reads the same before it runs a job."""
    if not jobs:
        return
    expected = content_of(track, models=models)
    if settings.engine == "local":
        with ProcessPoolExecutor(max_workers=settings.workers) as pool:
            futures = [pool.submit(_checked, fn, j, expected, track, models) for j in jobs]
            for f in futures:
                yield f.result()
        return
    ray, started = _ray_start(settings)
    try:
        task = ray.remote(num_cpus=1)(_checked)
        refs = [task.remote(fn, j, expected, track, models) for j in jobs]
        for ref in refs:
            try:
                yield ray.get(ref)
            except ray.exceptions.RayTaskError as e:
                raise e.as_instanceof_cause() from None
    finally:
        if started:
            ray.shutdown()
