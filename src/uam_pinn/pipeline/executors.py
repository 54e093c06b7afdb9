"""Run a stage's independent jobs (simulation chunks, ensemble shards) as Ray tasks.

Ray is an optional extra (``pip install -e '.[ray]'``); asking for ``executor: ray`` without it
stops the stage with one line saying so. Where the tasks run (``ray_address``):

- ``null`` (or ``local``): a local Ray instance started for the stage and stopped after it;
- ``auto``: the Ray cluster this machine is a node of (``ray start --head`` / ``--address``);
- ``HOST:PORT`` or ``ray://HOST:10001``: an existing cluster (GCS address or Ray Client).

On an existing cluster this package (``uam_pinn``) is shipped to the workers with the job
(Ray ``runtime_env`` ``py_modules``), so they run the code DVC hashed; its dependencies (numpy,
torch, pyarrow, ...) must be installed on the nodes. Task functions take and return plain data
(no paths on the driver's disk), so results are the same wherever a task runs.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from uam_pinn.errors import UserError


class Executor(str, Enum):
    """Where chunks and shards run (params ``*.executor``): worker processes here, or Ray tasks
    (``pip install -e '.[ray]'``)."""

    local = "local"
    ray = "ray"


class RayUnavailable(UserError, RuntimeError):
    """``executor: ray`` was asked for but Ray cannot be used; the message is one line."""


def require_ray(key: str) -> Any:
    """Import Ray or raise RayUnavailable naming the params key that asked for it."""
    try:
        import ray
    except ImportError:
        raise RayUnavailable(
            f"{key} = 'ray' needs Ray, which is not installed: pip install -e '.[ray]' "
            f"(or set {key}: local)") from None
    return ray


@contextmanager
def ray_session(address: str | None, key: str) -> Iterator[Any]:
    """Connect to (or start) Ray for the duration of the block; yields the ``ray`` module.

    A session this function started is shut down on exit; one that was already initialised
    (e.g. by a caller) is left running."""
    ray = require_ray(key)
    started = False
    if not ray.is_initialized():
        opts: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True}
        if address in (None, "local"):
            ray.init(address="local", num_cpus=os.cpu_count() or 1, **opts)
        else:
            package = str(Path(__file__).resolve().parents[1])  # the uam_pinn package
            try:
                ray.init(address=address, runtime_env={"py_modules": [package]}, **opts)
            except ConnectionError as err:
                raise RayUnavailable(f"cannot connect to the Ray cluster at {key.rsplit('.', 1)[0]}"
                                     f".ray_address = {address!r}: {err}") from None
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def map_tasks(fn: Callable[[Any], Any], jobs: Sequence[Any], *, address: str | None, key: str,
              num_cpus: float, num_gpus: float = 0.0,
              on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
    """``[fn(job) for job in jobs]`` as Ray tasks with ``num_cpus``/``num_gpus`` each.

    Results come back in job order; ``on_result(i, result)`` is called on the driver as each
    task finishes (progress bars, writing a chunk to disk). An exception raised inside a task
    is re-raised here as itself (not wrapped in Ray's traceback text)."""
    with ray_session(address, key) as ray:
        remote = ray.remote(num_cpus=num_cpus, num_gpus=num_gpus)(fn)
        refs = [remote.remote(job) for job in jobs]
        where = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(refs)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            i = where[done[0]]
            try:
                results[i] = ray.get(done[0])
            except ray.exceptions.RayTaskError as err:
                cause = getattr(err, "cause", None)
                for ref in pending:
                    ray.cancel(ref, force=True)
                raise (cause if isinstance(cause, BaseException) else err) from None
            if on_result is not None:
                on_result(i, results[i])
        return results


@dataclass(frozen=True, kw_only=True)
class RayMap:
    """A task map for the library (``remote=`` of ``sim.dataset.write_datasets`` and
    ``training.ensemble.train_ensemble``): ``RayMap(...)(fn, jobs, on_result=...)`` runs the
    jobs as Ray tasks with ``num_cpus``/``num_gpus`` each. Building one checks that Ray is
    installed, so a stage fails before any work."""

    address: str | None
    key: str  # the params key that chose Ray, named in errors
    num_cpus: float = 1.0
    num_gpus: float = 0.0

    def __post_init__(self) -> None:
        require_ray(self.key)

    def __call__(self, fn: Callable[[Any], Any], jobs: Sequence[Any],
                 on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
        return map_tasks(fn, jobs, address=self.address, key=self.key, num_cpus=self.num_cpus,
                         num_gpus=self.num_gpus, on_result=on_result)
