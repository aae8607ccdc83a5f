"""Ray-backed fan-out: sessions, chunking and a generic ordered map.

Ray is an optional extra (``pip install 'uavmj[ray]'``); this module imports it only when a
function needs it and says how to install it when it is missing.

Addresses (``address=``):

- ``None`` or ``"local"``: start a local Ray instance sized to this machine (``num_cpus``
  default ``os.cpu_count()``), shut down again when the work is done;
- ``"auto"``: connect to the Ray cluster already running on this machine's network
  (``ray start --head`` started it); ``"ray://HOST:PORT"`` (Ray client) or ``"HOST:PORT"``:
  connect to that cluster. A connected cluster is used as it is: nothing is resized or stopped.
- If Ray is already initialised in this process (a test, a notebook), that instance is used and
  left running, whatever the address.

A cluster address is probed before Ray is asked to connect (:func:`check_address`): a TCP
connection to its host and port must open within :data:`CONNECT_TIMEOUT_S` seconds, else a
:class:`RayAddressError` names the address (Ray itself would wait a minute or more, retrying).

On a multi-node cluster every node needs uavmj installed (the same version) and every path the
work reads or writes (policy files, scenario files, sweep folders) on a filesystem that all nodes
see at the same absolute path. Paths given relative to the current directory are made absolute
here before they are shipped.

Chunked Monte Carlo evaluation (:func:`uavmj.experiments.evaluation.run_chunked`) and any other
fan-out use :func:`map_ray`::

    from uavmj.experiments.distributed import chunk_bounds, map_ray
    from uavmj.experiments.evaluation import run_episodes, merge_raw

    jobs = [dict(stage="duel", attacker=a, defender=d, start=s, count=c)
            for a, d in pairs for s, c in chunk_bounds(episodes, 8)]
    parts = map_ray(run_episodes, jobs, shared=dict(config=cfg, seed=0, scenarios=None,
                    backend="single"), address="auto")   # results in the order of ``jobs``
"""

from __future__ import annotations

import contextlib
import os
import socket
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "CONNECT_TIMEOUT_S",
    "RayAddressError",
    "RayUnavailableError",
    "check_address",
    "chunk_bounds",
    "cluster_cpus",
    "map_ray",
    "ray_available",
    "ray_session",
    "require_ray",
]

INSTALL_HINT = "pip install 'uavmj[ray]'  (or: pip install 'ray[default]')"
#: object store of a local instance: the work passes configs, scenario lists and outcome lists
LOCAL_OBJECT_STORE_BYTES = 256 * 1024**2


#: seconds a cluster address has to accept a TCP connection (:func:`check_address`)
CONNECT_TIMEOUT_S = 5.0


class RayUnavailableError(RuntimeError):
    """Ray is needed but not installed (the message says how to install it)."""


class RayAddressError(ValueError):
    """A Ray cluster address does not parse or does not answer (the message names it)."""


def _host_port(address: str, flag: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``ray://HOST:PORT`` or ``HOST:PORT`` (``[::1]:PORT`` for IPv6);
    ``auto`` resolves as Ray does (``RAY_ADDRESS``, then the address file of a cluster started
    on this machine); None where there is nothing to probe (Ray then says so itself)."""
    if address == "auto":
        address = os.environ.get("RAY_ADDRESS", "").strip()
        if not address or address == "auto":
            tmp = os.environ.get("RAY_TMPDIR") or tempfile.gettempdir()
            try:
                address = (Path(tmp) / "ray" / "ray_current_cluster").read_text().strip()
            except (OSError, UnicodeDecodeError):
                return None
    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise RayAddressError(
            f"{flag} {address!r} is not an address: give auto, local, HOST:PORT or ray://HOST:PORT"
        )
    return host, int(port)


def check_address(
    address: str | None, *, timeout: float = CONNECT_TIMEOUT_S, flag: str = "--address"
) -> None:
    """A :class:`RayAddressError` unless the cluster at ``address`` accepts a TCP connection
    within ``timeout`` seconds (a new local instance, ``None`` or ``local``: nothing to probe)."""
    if is_local(address):
        return
    hp = _host_port(str(address), flag)
    if hp is None:
        return
    t0 = time.monotonic()
    try:
        with socket.create_connection(hp, timeout=timeout):
            pass
    except OSError as e:
        waited = time.monotonic() - t0
        why = "no answer" if isinstance(e, TimeoutError) else (e.strerror or type(e).__name__)
        raise RayAddressError(
            f"{flag} {address}: no Ray cluster answers at {hp[0]}:{hp[1]} ({why} after "
            f"{waited:.1f} s, timeout {timeout:g} s); start one with ray start --head, or "
            "check the address"
        ) from None


def ray_available() -> bool:
    """Whether ``import ray`` works."""
    try:
        import ray  # noqa: F401  # ray: optional and slow to import, only when asked
    except ImportError:
        return False
    return True


def require_ray():
    """The ``ray`` module, or :class:`RayUnavailableError` with the install line."""
    try:
        import ray  # ray: optional and slow to import, only when asked
    except ImportError:
        raise RayUnavailableError(f"Ray is not installed: {INSTALL_HINT}") from None
    return ray


def is_local(address: str | None) -> bool:
    """Whether ``address`` asks for a new local instance (``None`` or ``"local"``)."""
    return address is None or address == "local"


@contextlib.contextmanager
def ray_session(
    address: str | None = None, *, num_cpus: int | None = None, quiet: bool = True
) -> Iterator[Any]:
    """Ray initialised for the body of the ``with``; yields the ``ray`` module.

    Args:
        address: see the module docstring.
        num_cpus: CPUs of a new local instance (default ``os.cpu_count()``); not allowed with a
            cluster address (a cluster keeps its own resources).
        quiet: keep Ray's own start-up banner and worker log forwarding short.
    """
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    check_address(address)
    if is_local(address):
        n = num_cpus if num_cpus is not None else (os.cpu_count() or 1)
        if n < 1:
            raise ValueError(f"num_cpus = {n} must be at least 1")
        ray.init(
            num_cpus=n,
            include_dashboard=False,
            object_store_memory=LOCAL_OBJECT_STORE_BYTES,
            logging_level="WARNING" if quiet else "INFO",
            configure_logging=True,
        )
    else:
        if num_cpus is not None:
            raise ValueError(
                f"num_cpus applies to a new local instance; the cluster at {address} keeps its "
                "own resources"
            )
        ray.init(address=address, logging_level="WARNING" if quiet else "INFO")
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_cpus(ray) -> int:
    """CPUs of the connected cluster (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def chunk_bounds(episodes: int, chunks: int) -> list[tuple[int, int]]:
    """``(start, count)`` of ``chunks`` contiguous chunks covering ``0 .. episodes - 1``.

    Sizes differ by at most one (the first ``episodes % chunks`` are one longer); no chunk is
    empty (``chunks`` is capped at ``episodes``).
    """
    if episodes < 1:
        raise ValueError(f"episodes = {episodes} must be >= 1")
    if chunks < 1:
        raise ValueError(f"chunks = {chunks} must be >= 1")
    chunks = min(chunks, episodes)
    base, extra = divmod(episodes, chunks)
    out, start = [], 0
    for i in range(chunks):
        count = base + (1 if i < extra else 0)
        out.append((start, count))
        start += count
    return out


def _limit_threads(n: int) -> None:
    """Keep numeric libraries in a worker to the CPUs its task declared."""
    os.environ.setdefault("OMP_NUM_THREADS", str(n))
    try:
        import torch  # torch: slow to import, only inside a worker

        torch.set_num_threads(n)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


def _call(fn: Callable, threads: int, shared: dict, kwargs: dict):
    _limit_threads(threads)
    return fn(**shared, **kwargs)


def map_ray(
    fn: Callable[..., Any],
    kwargs_list: Sequence[dict],
    *,
    shared: dict | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    cpus_per_task: float = 1,
    on_result: Callable[[int, Any], None] | None = None,
) -> list:
    """``[fn(**shared, **kw) for kw in kwargs_list]`` as Ray tasks; results in input order.

    Args:
        fn: a module-level function (importable on the workers).
        kwargs_list: the keyword arguments of each call.
        shared: keyword arguments common to every call; put in the object store once.
        address: see the module docstring.
        num_cpus: CPUs of a new local instance (see :func:`ray_session`).
        cpus_per_task: the CPUs each task declares (torch threads follow it, at least 1).
        on_result: called as ``on_result(index, result)`` as each task finishes (any order).

    A task's exception is raised here (as Ray's ``RayTaskError`` wrapping it) after the other
    tasks have been cancelled.
    """
    kwargs_list = list(kwargs_list)
    if not kwargs_list:
        return []
    with ray_session(address, num_cpus=num_cpus) as ray:
        threads = max(1, int(cpus_per_task))
        remote = ray.remote(num_cpus=cpus_per_task, max_retries=0)(_call)
        shared_ref = ray.put(dict(shared or {}))
        refs = [remote.remote(fn, threads, shared_ref, kw) for kw in kwargs_list]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(refs)
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    i = index[ref]
                    results[i] = ray.get(ref)
                    if on_result is not None:
                        on_result(i, results[i])
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        return results


def _absolute_spec(spec):
    """A policy SPEC that names an existing local path, made absolute (workers' cwd differ)."""
    if isinstance(spec, (str, Path)) and not str(spec).startswith(
        ("shipped:", "heuristic", "scripted")
    ):
        p = Path(spec)
        if p.exists():
            return str(p.resolve())
    return spec
