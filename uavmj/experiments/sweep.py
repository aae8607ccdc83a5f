"""Running a sweep's jobs (``uavmj sweep``, :mod:`uavmj.cli.sweep`): on Ray or in this process.

Example::

    uavmj sweep --seeds 0-9 --runs curriculum --out sweeps/paper10 --preset paper
    uavmj sweep --seeds 0,3,5 --runs stage1,stage2 --out sweeps/s12 --address auto

What runs in which order, and the folder layout: :mod:`uavmj.experiments.sweep_plan`. Every job
declares one CPU (torch runs one thread) and starts when its dependencies have finished.

Where it runs: with no ``--address`` a local Ray instance sized to this machine; with
``--address auto`` or ``ray://HOST:PORT`` an existing cluster, used as it is (every node needs
uavmj and must see ``--out`` at the same absolute path, e.g. on NFS). Without Ray installed
(``pip install 'uavmj[ray]'``), or with ``--no-ray``, the same jobs run one after another in
this process.

Interrupted and started again with the same command, a sweep skips the jobs that finished and
resumes the others from their group checkpoints (:func:`uavmj.agents.training.train`). A sweep
folder is tied to its config (only ``ddpg.episodes`` may grow) and to the algorithm of its
one-side runs (``--algo``, default DDPG; ``sweep.json`` records it), and only one writer at a
time may use it (:mod:`uavmj.sim.locks`: the sweep holds its folder, each job its run's folders).
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavmj.agents.algorithms import default_algorithm
from uavmj.agents.runlog import read_run_info
from uavmj.agents.training import train
from uavmj.experiments import distributed
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.seeds import SweepError, default_group_size
from uavmj.experiments.sweep_plan import (
    DEFAULT_EVAL_SEED,
    EVAL_FILE,
    Job,
    eval_is_current,
    evals_are_current,
    plan_sweep,
)
from uavmj.sim.atomic import atomic_write_json
from uavmj.sim.config import Config, config_diff, config_to_dict
from uavmj.sim.inputs import RESULT_FILE_LIMIT, load_json_file
from uavmj.sim.locks import folder_lock

__all__ = ["Manifest", "evaluate_job", "run_sweep", "train_job"]

MANIFEST = "sweep.json"
MANIFEST_FORMAT = "uavmj-sweep"


# ----------------------------------------------------------------------------- the work
def _clean(x):
    """JSON-safe: NaN and inf become None, paths strings, nested containers cleaned."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def train_job(spec, *_deps, eval_args: list[dict] | None = None) -> dict:
    """The worker's task: train (resume, or skip when finished) one group's run, then evaluate
    each seed's. ``_deps``, the results of the jobs it waits for, only order the Ray tasks."""
    distributed._limit_threads(1)
    t0 = time.time()
    result = train(spec)
    summary = {
        "episodes": result.episodes,
        "session_episodes": result.session_episodes,
        "env_steps": result.env_steps,
        "updates": result.updates,
        "wall_s": round(result.wall_s, 2),
        "success100": result.success100,
        "mean100": result.mean100,
        "env_steps_per_s": result.env_steps_per_s,
        "updates_per_s": result.updates_per_s,
        "idle_fraction": round(result.idle_fraction, 4),
        "done": result.done,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "job_seconds": round(time.time() - t0, 2),
    }
    per_seed = {}
    for i, (seed, r) in enumerate(zip(spec.seed_list(), result.per_seed, strict=True)):
        per_seed[str(seed)] = {"success100": r.success100, "mean100": r.mean100}
        if eval_args is not None and result.done:
            per_seed[str(seed)]["eval"] = evaluate_job(Path(r.out), eval_args[i])
    summary["per_seed"] = per_seed
    return _clean(summary)


def evaluate_job(run_dir: Path, eval_args: dict) -> dict:
    """Evaluate a finished run into ``run_dir/eval.json`` (skipped when current)."""
    path = Path(run_dir) / EVAL_FILE
    if eval_is_current(run_dir, eval_args):
        ev = load_json_file(path, "evaluation file", RESULT_FILE_LIMIT)
    else:
        info = read_run_info(Path(run_dir) / "run.json")
        ev = evaluate(**eval_args)
        ev.pop("episode_outcomes", None)
        ev["trained_episodes"] = info.get("episodes_done")
        atomic_write_json(path, _clean(ev))
    return {k: ev.get(k) for k in ("episodes", "attacker_win_rate", "defender_win_rate")}


# ----------------------------------------------------------------------------- the manifest
class Manifest:
    """``sweep.json``: written atomically by the driver after every change. A folder's config
    (but ``ddpg.episodes``) and ``algo`` stay those it was begun with."""

    def __init__(self, out: Path, config_dict: dict, algo: str | None = None, **fields) -> None:
        algo = algo or default_algorithm(False)
        self.path = Path(out) / MANIFEST
        old = read_manifest(self.path)
        if old is not None:
            # a key missing from the manifest is read as its default, not as a difference
            diff = [
                d
                for d in config_diff(
                    old.get("config", {}),
                    config_dict,
                    defaults=config_to_dict(Config()),
                    label="sweep",
                )
                if not d.startswith("ddpg.episodes:")
            ]
            if diff:
                raise SweepError(
                    f"{out} holds a sweep with another config ({'; '.join(diff)}): choose "
                    "another --out"
                )
            # a manifest without algo predates --algo: DDPG's
            begun = old.get("algo") or default_algorithm(False)
            if begun != algo:
                raise SweepError(
                    f"{out} holds a sweep of --algo {begun} ({self.path}), not {algo}: resume "
                    f"it with --algo {begun}, or choose another --out"
                )
        self.data = {
            "format": MANIFEST_FORMAT,
            "version": 1,
            "created": (old or {}).get("created", time.strftime("%Y-%m-%dT%H:%M:%S%z")),
            "algo": algo,
            **fields,
            "config": config_dict,
            "seeds": sorted(set((old or {}).get("seeds", [])) | set(fields.get("seeds", []))),
            "jobs": (old or {}).get("jobs", {}),
            "sessions": (old or {}).get("sessions", []),
        }

    def job(self, key: str, **fields) -> None:
        self.data["jobs"].setdefault(key, {}).update(_clean(fields))
        self.write()

    def write(self) -> None:
        self.data["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        atomic_write_json(self.path, self.data)


# ----------------------------------------------------------------------------- running
def _error_line(e: BaseException) -> str:
    cause = getattr(e, "cause", None)  # ray.exceptions.RayTaskError keeps the original
    e = cause if isinstance(cause, BaseException) else e
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[-1] if text else ''}"


def _run_in_process(jobs, manifest, log) -> None:
    failed: dict[str, str] = {}
    for job in jobs:
        blocked = [d for d in job.deps if d in failed]
        if blocked:
            manifest.job(job.key, status="blocked", error=f"needs {blocked[0]}, which failed")
            failed[job.key] = "blocked"
            log(f"[{job.key}] not run: needs {blocked[0]}, which failed")
            continue
        manifest.job(job.key, status="running", started=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        try:
            summary = train_job(job.spec, eval_args=job.eval_args)
        except KeyboardInterrupt:
            manifest.job(job.key, status="interrupted")
            raise
        except Exception as e:  # one job's failure does not stop the other groups
            failed[job.key] = _error_line(e)
            manifest.job(job.key, status="failed", error=failed[job.key])
            log(f"[{job.key}] failed: {failed[job.key]}")
            continue
        _record(job, summary, manifest, log)


def _record(job: Job, summary: dict, manifest: Manifest, log) -> None:
    status = "done" if summary.get("done") else f"stopped at episode {summary.get('episodes')}"
    manifest.job(
        job.key, status=status, finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"), result=summary
    )
    s = summary.get("success100")
    line = (
        f"[{job.key}] {status}: {summary.get('session_episodes')} episodes this session "
        f"({summary.get('episodes')} in all) x {len(job.seeds)} seed(s), "
        f"{summary.get('job_seconds')} s, mean success100 {'-' if s is None else f'{s:.0%}'} "
        f"on {summary.get('host')}"
    )
    for seed, r in (summary.get("per_seed") or {}).items():
        ev = r.get("eval")
        if ev:
            line += (
                f"\n  seed {seed}: eval ({ev['episodes']} episodes) attacker "
                f"{ev['attacker_win_rate']:.1%}, defender {ev['defender_win_rate']:.1%}"
            )
    log(line)
    if not (job.seed_dirs[0] / "run.json").is_file():
        log(
            f"  warning: {job.key} ran on {summary.get('host')} and its folder "
            f"{job.seed_dirs[0]} is not visible here: on a cluster, --out must be on a "
            "filesystem all nodes share"
        )


def _run_on_ray(ray, jobs, manifest, log) -> None:
    # a retry after a lost worker or node resumes from the group's checkpoint
    task = ray.remote(num_cpus=1, max_retries=2)(train_job)
    refs: dict[str, Any] = {}
    owner: dict[Any, Job] = {}
    for job in jobs:  # dependency order: a job's deps are submitted before it
        dep_refs = [refs[d] for d in job.deps if d in refs]
        ref = task.options(name=job.key).remote(job.spec, *dep_refs, eval_args=job.eval_args)
        refs[job.key] = ref
        owner[ref] = job
        manifest.job(job.key, status="queued", deps=job.deps)
    pending = list(owner)
    failed: dict[str, str] = {}
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                job = owner[ref]
                try:
                    summary = ray.get(ref)
                except Exception as e:
                    bad = next((d for d in job.deps if d in failed), None)
                    if bad is not None:
                        failed[job.key] = "blocked"
                        manifest.job(job.key, status="blocked", error=f"needs {bad}, which failed")
                        log(f"[{job.key}] not run: needs {bad}, which failed")
                    else:
                        failed[job.key] = _error_line(e)
                        manifest.job(job.key, status="failed", error=failed[job.key])
                        log(f"[{job.key}] failed: {failed[job.key]}")
                    continue
                _record(job, summary, manifest, log)
    except BaseException:
        for ref in pending:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        for ref in pending:
            manifest.job(owner[ref].key, status="interrupted")
        raise


def run_sweep(
    out: str | Path,
    config,
    seeds: list[int],
    runs: tuple[str, ...],
    *,
    preset: str | None = None,
    algo: str | None = None,
    address: str | None = None,
    use_ray: bool | None = None,
    num_cpus: int | None = None,
    group_size: int | None = None,
    eval_episodes: int = 0,
    eval_seed: int = DEFAULT_EVAL_SEED,
    eval_backend: str = "batch",
    log: Callable[[str], None] = print,
) -> dict:
    """Run a sweep (see the module docstring); returns the manifest's data.

    Args:
        out: the sweep folder.
        config: the config of every run (``uavmj.agents.presets.build_config``).
        seeds, runs: what to run (:func:`~uavmj.experiments.seeds.parse_seeds`,
            :func:`~uavmj.experiments.sweep_plan.parse_runs`).
        preset: recorded in each run.json and the manifest.
        algo: the algorithm of the one-side runs (stages 1-3; default DDPG; the ``maddpg`` run
            stays MADDPG), recorded in the manifest: a folder keeps the one it was begun with.
        address: Ray address (None: a new local instance).
        use_ray: None: Ray if installed; False: in-process; True: Ray or an error.
        num_cpus: CPUs of a new local Ray instance (default: this machine's); without Ray,
            the CPUs the default group size is computed for.
        group_size: at most this many seeds per group (default: the size the folder's manifest
            recorded, else ``ceil(len(seeds) / CPUs)``).
        eval_episodes: after training, evaluate each seed's run on this many episodes (0: none).
        eval_seed: layout seed of the evaluations (the same for every seed and arm).
        eval_backend: ``single`` or ``batch`` (see :mod:`uavmj.experiments.evaluation`).
        log: where progress lines go.
    """
    out = Path(out).resolve()
    seeds = sorted(set(seeds))
    if use_ray is None:
        use_ray = distributed.ray_available()
        if not use_ray and not distributed.is_local(address):
            raise SweepError(
                f"--address {address} needs Ray, which is not installed: {distributed.INSTALL_HINT}"
            )
    elif use_ray and not distributed.ray_available():
        raise SweepError(f"Ray is not installed: {distributed.INSTALL_HINT}")
    if eval_episodes < 0:
        raise SweepError(f"eval episodes = {eval_episodes} must be >= 0")
    if group_size is not None and group_size < 1:
        raise SweepError(f"--group-size {group_size} must be at least 1")
    recorded = _old(out).get("group_size")
    local_cpus = num_cpus if num_cpus is not None else (os.cpu_count() or 1)

    def plan(cpus: int) -> tuple[int, list[Job]]:
        size = group_size or recorded or default_group_size(len(seeds), cpus)
        jobs = plan_sweep(
            out,
            config,
            seeds,
            runs,
            group_size=size,
            preset=preset,
            algo=algo,
            eval_episodes=eval_episodes,
            eval_seed=eval_seed,
            eval_backend=eval_backend,
        )
        return size, jobs

    # another config or algorithm is refused before anything else
    Manifest(out, config_to_dict(config), algo=algo)
    size, jobs = plan(local_cpus)  # errors (a missing dependency) before Ray starts
    with folder_lock(out), contextlib.ExitStack() as stack:
        mode = "ray" if use_ray else "in-process"
        info: dict[str, Any] = {}
        if use_ray:
            ray = stack.enter_context(distributed.ray_session(address, num_cpus=num_cpus))
            cpus = distributed.cluster_cpus(ray)
            if cpus != local_cpus:
                size, jobs = plan(cpus)
            where = "a new local instance" if distributed.is_local(address) else address
            log(f"Ray {ray.__version__} on {where}: {cpus} CPUs, one CPU per group of seeds")
            info = {"cpus": cpus, "ray": ray.__version__}
        manifest = Manifest(
            out,
            config_to_dict(config),
            algo=algo,
            preset=preset,
            runs=list(dict.fromkeys([*_old(out).get("runs", []), *runs])),
            seeds=seeds,
            group_size=size,
            eval={"episodes": eval_episodes, "seed": eval_seed, "backend": eval_backend}
            if eval_episodes
            else None,
        )
        todo = []
        for job in jobs:
            manifest.data["jobs"].setdefault(job.key, {}).update(
                seeds=list(job.seeds),
                run=job.run,
                stage=job.stage,
                group_dir=str(job.spec.out),
                dirs=[str(d) for d in job.seed_dirs],
                deps=job.deps,
            )
            if job.finished and evals_are_current(job):
                manifest.data["jobs"][job.key]["status"] = "done"
            else:
                todo.append(job)
        n_done = len(jobs) - len(todo)
        groups = list(dict.fromkeys(j.group for j in jobs))
        session = {
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "mode": mode,
            "address": address,
            "groups": groups,
            "jobs": len(todo),
            "planned": [j.key for j in jobs],
            "command": sys.argv,
            **info,
        }
        manifest.data["sessions"].append(session)
        manifest.write()
        log(
            f"sweep {out}: {len(seeds)} seed(s) in {len(groups)} group(s) of at most {size} "
            f"x {len(runs)} run(s) = {len(jobs)} jobs; {n_done} finished earlier, "
            f"{len(todo)} to run"
        )
        t0 = time.perf_counter()
        try:
            if todo and use_ray:
                _run_on_ray(ray, todo, manifest, log)
            elif todo:
                no_ray = use_ray is False and distributed.ray_available()
                why = "--no-ray" if no_ray else "Ray is not installed"
                log(
                    f"{why}: running the {len(todo)} jobs one after another in this process "
                    f"(for parallel groups: {distributed.INSTALL_HINT})"
                )
                _run_in_process(todo, manifest, log)
        finally:
            session["wall_s"] = round(time.perf_counter() - t0, 1)
            manifest.write()
    statuses = [manifest.data["jobs"][j.key].get("status") for j in jobs]
    log(
        f"sweep {out}: {statuses.count('done')}/{len(jobs)} jobs done in "
        f"{session['wall_s']:.0f} s; manifest {manifest.path}"
    )
    return manifest.data


def _old(out: Path) -> dict:
    """The folder's manifest as it was (empty when there is none or it does not read: the
    :class:`Manifest` then says why)."""
    try:
        return read_manifest(out / MANIFEST) or {}
    except SweepError:
        return {}


#: the fields of a manifest the driver reads, and their JSON types
_MANIFEST_FIELDS = {"config": dict, "jobs": dict, "sessions": list, "seeds": list, "runs": list}


def read_manifest(path: Path) -> dict | None:
    """A ``sweep.json`` (None where there is none): a regular file of at most
    :data:`~uavmj.sim.inputs.RESULT_FILE_LIMIT` bytes holding a uavmj manifest, else a
    :class:`SweepError` naming it."""
    if not os.path.lexists(path):
        return None
    old = load_json_file(path, "sweep manifest", RESULT_FILE_LIMIT, SweepError)
    if old.get("format") != MANIFEST_FORMAT:
        raise SweepError(f"{path} is not a uavmj sweep manifest: repair or delete it")
    for key, kind in _MANIFEST_FIELDS.items():
        if not isinstance(old.get(key, kind()), kind):
            raise SweepError(
                f"sweep manifest {path}: {key} must be a JSON "
                f"{'object' if kind is dict else 'array'}: repair or delete it (the runs are kept)"
            )
    size = old.get("group_size")
    counts = [*old.get("seeds", []), *([] if size is None else [size])]
    if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in counts):
        raise SweepError(
            f"sweep manifest {path}: seeds and group_size must be integers: repair or delete it"
        )
    return old
