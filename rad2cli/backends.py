"""Where chunks of work run: in this process (``local``) or on Ray workers (``ray``).

One small protocol, :class:`Backend`: ``map(fn, items) -> list`` returns ``fn(item)`` for
every item, in the items' order, whatever order they finished in. ``fn`` must be a
top-level function (workers import it by name) and each item a small, plain description
of the work (dataset path + clip ids, planner specs with checkpoint paths, a config, a
seed): workers read clips and checkpoints themselves and keep their own caches (the
reference-BEV cache), never receive pickled models or arrays they could read.

:class:`RayBackend` runs ``num_workers`` long-lived worker actors (one CPU each). An item
with a ``shard_key`` goes to the worker ``crc32(key) % num_workers`` when that worker is
free or nearly so, so the same clips land on the same worker from one call to the next
(its caches stay warm); an idle worker takes any item left (work stealing), so a slow
shard does not hold the others up. Results never depend on the assignment: every
environment draws from its own seed. A worker that dies mid-task is restarted and the
task retried (``max_retries`` times); the driver then sees the same result.
"""

from __future__ import annotations

import os
import zlib
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Protocol, Sequence

from rad2cli.errors import Rad2InputError

BACKENDS = ("local", "ray")


class Backend(Protocol):
    """Runs ``fn`` over ``items``; results in the items' order."""

    name: str

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], *,
            on_result: Callable[[int, Any], None] | None = None) -> list:
        """``[fn(x) for x in items]``; ``on_result(i, result)`` as each result arrives."""
        ...

    def close(self) -> None:
        ...


class LocalBackend:
    """A plain loop in this process (the default; no dependency)."""

    name = "local"

    def map(self, fn, items, *, on_result=None) -> list:
        out = []
        for i, x in enumerate(items):
            out.append(fn(x))
            if on_result is not None:
                on_result(i, out[-1])
        return out

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def shard_of(key: str, num_workers: int) -> int:
    """The worker a shard key prefers: ``crc32(key) % num_workers`` (stable across runs and
    machines, unlike Python's salted ``hash``)."""
    return zlib.crc32(str(key).encode()) % max(1, int(num_workers))


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Refuse a ``[ray://]HOST:PORT`` nobody listens on (Ray itself retries for minutes)."""
    import socket

    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return  # "auto" and other forms: Ray resolves them
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise Rad2InputError(f"cannot reach Ray at {address}: {e.strerror or e}", field="ray-address") from None


def _import_ray():
    try:
        import ray
    except ImportError:
        raise Rad2InputError("the ray backend needs Ray: install rad2cli[ray] (pip install 'rad2cli[ray]')",
                             field="backend") from None
    return ray


class _Worker:
    """One Ray worker process: runs the functions it is given (their module-level caches
    persist between tasks)."""

    def __init__(self, env: dict[str, str]):
        os.environ.update(env)
        import torch

        torch.set_num_threads(1)

    def run(self, fn, item):
        return fn(item)

    def pid(self) -> int:
        return os.getpid()


class RayBackend:
    """Ray workers: a local Ray instance (``address`` None) or an existing cluster
    (``address="auto"``, ``"ray://HOST:10001"`` or ``"HOST:6379"``).

    num_workers: worker actors, one CPU each (default: the CPUs Ray offers; a local
    instance is started with that many CPUs). max_retries: times a task is retried when
    its worker dies (the worker is restarted). in_flight: tasks queued per worker, so a
    worker never waits on the driver between tasks. object_store_memory: bytes of a
    local instance's object store (None: Ray's default).
    """

    name = "ray"

    def __init__(self, address: str | None = None, num_workers: int | None = None, *, max_retries: int = 3,
                 in_flight: int = 2, object_store_memory: int | None = None):
        if num_workers is not None and num_workers < 1:
            raise Rad2InputError("--workers must be at least 1", field="workers")
        self.address, self.max_retries, self.in_flight = address, int(max_retries), max(1, int(in_flight))
        self._ray = _import_ray()
        self._started = False
        if not self._ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address is None and not os.environ.get("RAY_ADDRESS"):  # start a local instance
                kw["num_cpus"] = num_workers or os.cpu_count() or 1
                if object_store_memory is not None:
                    kw["object_store_memory"] = int(object_store_memory)
            if address is not None:
                check_reachable(address)
            try:
                self._ray.init(address=address, **kw)
            except (ConnectionError, ValueError, RuntimeError) as e:
                raise Rad2InputError(f"cannot connect to Ray at {address!r}: {e}".splitlines()[0],
                                     field="ray-address") from None
            self._started = True
        cpus = int(self._ray.cluster_resources().get("CPU", 1))
        self.num_workers = int(num_workers or max(1, cpus))
        env = {k: v for k, v in os.environ.items()
               if k in ("RAD2_HOME", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")}
        actor = self._ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=self.max_retries)(_Worker)
        self._workers = [actor.remote(env) for _ in range(self.num_workers)]

    def put(self, obj):
        """``obj`` in the object store, once; tasks that name the reference share it."""
        return self._ray.put(obj)

    def worker_pids(self) -> list[int]:
        """The workers' process ids (for tests that kill one)."""
        return self._ray.get([w.pid.remote() for w in self._workers])

    def map(self, fn, items, *, on_result=None) -> list:
        """Submit at most ``in_flight`` tasks per worker; an item with ``shard_key`` prefers
        its worker, an idle worker steals any pending item."""
        ray = self._ray
        items = list(items)
        n = self.num_workers
        queues = [deque() for _ in range(n)]
        for i, x in enumerate(items):
            key = getattr(x, "shard_key", None)
            queues[shard_of(key, n) if key is not None else i % n].append(i)
        fn_ref = ray.put(fn)  # the function by name, once
        pending: dict = {}  # ObjectRef -> (item index, worker)
        load = [0] * n
        out: list = [None] * len(items)

        def take(w: int) -> int | None:
            if queues[w]:
                return queues[w].popleft()
            longest = max(range(n), key=lambda j: len(queues[j]))
            return queues[longest].pop() if queues[longest] else None  # steal from the back

        def fill() -> None:
            # level by level (every worker one task, then a second, ...): with fewer tasks
            # than workers × in_flight the first worker must not queue them all
            for level in range(1, self.in_flight + 1):
                for w in range(n):
                    if load[w] < level:
                        i = take(w)
                        if i is None:
                            return
                        pending[self._workers[w].run.remote(fn_ref, items[i])] = (i, w)
                        load[w] += 1

        fill()
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i, w = pending.pop(ref)
                load[w] -= 1
                try:
                    out[i] = ray.get(ref)
                except ray.exceptions.RayTaskError as e:
                    cause = getattr(e, "cause", None)
                    if isinstance(cause, Rad2InputError):  # bad input found by a worker: one line, exit 2
                        raise cause from None
                    raise
                if on_result is not None:
                    on_result(i, out[i])
            fill()
        return out

    def close(self) -> None:
        """Stop the workers (and the local Ray instance this backend started)."""
        for w in self._workers:
            try:
                self._ray.kill(w)
            except Exception:  # noqa: BLE001 - already gone
                pass
        self._workers = []
        if self._started:
            self._ray.shutdown()
            self._started = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_backend(name: str = "local", address: str | None = None, num_workers: int | None = None, *,
                 in_flight: int = 2) -> Backend:
    """The backend named on the command line (``--backend``, ``--ray-address``, ``--workers``).
    ``in_flight``: tasks queued per Ray worker (1 for tasks of minutes, where a task queued
    behind a long one would wait while another worker idles)."""
    if name == "local":
        if address is not None:
            raise Rad2InputError("--ray-address needs --backend ray", field="ray-address")
        return LocalBackend()
    if name == "ray":
        return RayBackend(address, num_workers, in_flight=in_flight)
    raise Rad2InputError(f"unknown backend {name!r}; expected one of {list(BACKENDS)}", field="backend")


def check_backend(backend: str, ray_address: str | None, workers: int | None) -> None:
    """Refuse an unknown backend, --ray-address without ray, --workers under 1."""
    if backend not in BACKENDS:
        raise Rad2InputError(f"--backend must be one of {', '.join(BACKENDS)}, not {backend!r}", field="backend")
    if ray_address is not None and backend != "ray":
        raise Rad2InputError("--ray-address needs --backend ray", field="ray-address")
    if workers is not None and workers < 1:
        raise Rad2InputError("--workers must be at least 1", field="workers")


@dataclass(frozen=True)
class Execution:
    """Where a stage runs: its backend (this process or Ray workers) and the device of the
    networks in this process. Part of every config that runs work (``rad2 sim run``, ``eval``,
    ``curate``, ``rl``) as its ``execution`` field, whose keys are also accepted flat
    (``--set backend=ray``, ``--backend ray``, an earlier run's flat ``config.toml``). None of
    it changes a result (results depend neither on the backend nor on the workers; CUDA
    differs from CPU in the last digits).
    """

    backend: str = "local"
    """Where the rollout chunks run: "local" (this process) or "ray" (Ray workers, which read
    clips and checkpoints themselves)."""
    ray_address: str | None = None
    """Ray cluster to join ("auto", "HOST:6379", "ray://HOST:10001"); None: a local Ray instance."""
    workers: int | None = None
    """Ray workers, one CPU each (None: all the CPUs Ray offers)."""
    device: str = "cpu"
    """Where this process runs the networks: "cpu" (a seed fixes every result) or "cuda[:N]" (a
    GPU; the simulator stays on the CPU, results differ from the CPU's in the last digits; Ray
    workers run on the CPU)."""

    def __post_init__(self):
        from rad2cli.models.device import check_device_name

        check_backend(self.backend, self.ray_address, self.workers)
        check_device_name(self.device)

    def make_backend(self, *, in_flight: int = 2) -> Backend:
        """:func:`make_backend` of these settings."""
        return make_backend(self.backend, self.ray_address, self.workers, in_flight=in_flight)
