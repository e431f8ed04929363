"""Running an experiment's pending runs: serially in this process, or on Ray.

Ray (``ray`` from PyPI; optional at run time): ``address=None`` starts a local cluster of this
machine's CPUs and GPUs, else joins the cluster at ``address`` (``auto`` or ``host:port``; its
nodes need the project installed at the same commit; each record says which commit ran it).
Workers are actors, so a worker builds the collision term and certifier once and reuses them for
every run it gets (planner.experiments.spec.execute_run's cache):

- CUDA runs: one worker per ``gpus_per_run`` of a GPU (1: one per card; 0.25: four runs share a
  card, for runs that do not fill one, e.g. N = 200), each ``cpus_per_run`` CPUs;
- CPU runs: one worker per ``cpus_per_run`` CPUs, torch limited to that many threads.

Runs go out as workers free up; each record comes back to the driver, which appends it to the
results file at once, so the file and the progress bar advance run by run in either mode.
The records are the same as a serial run's (tests/test_experiments.py), except the timing fields.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable

from planner.errors import InputError, RunInterrupted
from planner.experiments.spec import execute_run

__all__ = ["ray_available", "run_serial", "run_ray", "Progress"]

#: the Ray driver's longest wait for a record [s] before it looks at its signals again
WAIT_S = 1.0


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


class Progress:
    """A progress bar over runs on ``stream``: one line per finished run, prefixed by the bar."""

    def __init__(self, total: int, stream=None, width: int = 24, shown: tuple[str, ...] = ()):
        """shown: parameter names printed with each run (those the grid varies)."""
        self.total, self.done, self.failed, self.stream, self.width = total, 0, 0, stream or sys.stderr, width
        self.shown = shown
        self.successes, self.start = 0, time.perf_counter()

    def update(self, record: dict) -> None:
        self.done += 1
        elapsed = time.perf_counter() - self.start
        filled = int(self.width * self.done / max(self.total, 1))
        eta = elapsed / self.done * (self.total - self.done)
        bar = f"[{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total}"
        where = f"{record.get('dynamics')} {record.get('task_set')} task {record.get('task')} run {record.get('run')}"
        parameters = record.get("parameters", {})
        where += "".join(f" {k}={parameters[k]}" for k in self.shown if k in parameters)
        if "error" in record:
            self.failed += 1
            text = f"ERROR {record['error'].strip().splitlines()[-1]}"
        else:
            o = record["outcome"]
            self.successes += bool(o["success"])
            ttg = "-" if o["time_to_goal_s"] is None else f"{o['time_to_goal_s']:.2f} s"
            text = (f"{'reached' if o['success'] else 'FAILED '} in {o['steps']} steps, TTG {ttg}, "
                    f"cert. failures {o['certification_failures']}, audit {o['audit']['collision_frequency']:.3f}, "
                    f"{record['run_wall_s']:.1f} s")  # fmt: skip
        print(f"{bar} {where}: {text} | {self.successes} ok, {elapsed / 60:.1f} min, eta {eta / 60:.1f} min",
              file=self.stream, flush=True)  # fmt: skip


def _safe_execute(run: dict, cache: dict, threads: int | None) -> dict:
    try:
        return execute_run(run, cache, threads=threads)
    except RunInterrupted:  # stopped on request, its checkpoint saved: not a broken run
        raise
    except Exception:  # noqa: BLE001 - one broken run must not stop a grid of hundreds
        return {"id": run["id"], "dynamics": run["dynamics"], "task_set": run["task_set"], "task": run["task"],
                "run": run["run"], "parameters": run["parameters"], "error": traceback.format_exc()}  # fmt: skip


def run_serial(
    runs: list[dict],
    on_result: Callable[[dict], None],
    *,
    threads: int | None = None,
    deadline: float | None = None,
    estimate: Callable[[dict], float | None] | None = None,
    on_start: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Every run in this process, in order; ``on_result(record)`` after each. With ``deadline`` (a
    ``time.monotonic()`` value): a run is started only where its ``estimate(run)`` [s] (None:
    unknown, started) fits in the time left, and none once the time is up; the runs left out
    are returned, for a later call (a run cut off by a time limit is lost whole unless it saves
    checkpoints, ``riskmppi experiment --checkpoints``; ``--deadline`` hands the runs over
    longest first).
    ``on_start(run)`` before each run that is started."""
    cache: dict = {}
    deferred: list[dict] = []
    for run in runs:
        if deadline is not None:
            left = deadline - time.monotonic()
            guess = estimate(run) if estimate is not None else None
            if left <= 0 or (guess is not None and guess > left):
                deferred.append(run)
                continue
        if on_start is not None:
            on_start(run)
        on_result(_safe_execute(run, cache, threads))
    return deferred


class _Worker:
    """A Ray actor: one process that keeps its cache between runs."""

    def __init__(self, threads: int | None):
        self.cache, self.threads = {}, threads

    def execute(self, run: dict) -> dict:
        if str(run["device"]).startswith("cuda"):
            run = {**run, "device": "cuda:0"}  # Ray sets CUDA_VISIBLE_DEVICES to this actor's card
        return _safe_execute(run, self.cache, self.threads)


def run_ray(
    runs: list[dict],
    on_result: Callable[[dict], None],
    *,
    address: str | None = None,
    gpus_per_run: float = 1.0,
    cpus_per_run: float = 1.0,
    workers: int | None = None,
    num_cpus: int | None = None,
    threads: int | None = None,
    on_start: Callable[[dict, int], None] | None = None,
    stop: Callable[[], object] | None = None,
) -> dict:
    """The runs on Ray (module docstring); returns {"workers", "gpus_per_worker", "cpus_per_worker"}.
    ``on_start(run, workers)`` as each run goes out to a free worker (``workers``: how many share
    the cluster), ``on_result(record)`` as each comes back. The driver waits in steps of
    ``WAIT_S``, so that its signal handlers run while the workers do (a SIGTERM's note of the runs
    in flight, planner/commands/experiment.py). ``stop()`` is asked after each wait; once it is
    true, no run goes out and the driver leaves (Ray shut down, the runs in flight lost)."""
    import ray

    if not runs:
        return {"workers": 0}
    started_here = not ray.is_initialized()
    if started_here:
        options = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        handler = signal.getsignal(signal.SIGTERM)
        if address:
            ray.init(address=address, **options)
        else:
            ray.init(num_cpus=num_cpus, object_store_memory=200 * 2**20, **options)
        if callable(handler) and threading.current_thread() is threading.main_thread():
            # Ray's core puts a failure handler of its own on SIGTERM (it aborts the driver): the
            # caller's goes back, so that a time limit's SIGTERM is noted and Ray shut down
            signal.signal(signal.SIGTERM, handler)
    try:
        resources = ray.cluster_resources()
        cuda = str(runs[0]["device"]).startswith("cuda")
        if cuda:
            gpus = resources.get("GPU", 0.0)
            if gpus <= 0:
                raise InputError("the runs are on CUDA but the Ray cluster has no GPU (use --device cpu)")
            count = int(math.floor(gpus / gpus_per_run + 1e-9))
            options = {"num_gpus": gpus_per_run, "num_cpus": cpus_per_run}
        else:
            count = int(math.floor(resources.get("CPU", 1.0) / cpus_per_run + 1e-9))
            options = {"num_gpus": 0, "num_cpus": cpus_per_run}
        count = max(1, min(count, len(runs), workers or len(runs)))
        worker_threads = threads or (None if cuda else max(1, int(cpus_per_run)))
        actor = ray.remote(**options)(_Worker)
        queue = list(reversed(runs))
        in_flight: dict = {}  # object ref -> its worker

        def send(worker) -> None:
            run = queue.pop()
            if on_start is not None:
                on_start(run, count)
            in_flight[worker.execute.remote(run)] = worker

        for worker in [actor.remote(worker_threads) for _ in range(count)]:
            send(worker)
        while in_flight:
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=WAIT_S)
            free = []
            for ref in ready:
                free.append(in_flight.pop(ref))
                on_result(ray.get(ref))
            if stop is not None and stop():
                break
            for worker in free[: len(queue)]:
                send(worker)
        return {"workers": count, "gpus_per_worker": options["num_gpus"], "cpus_per_worker": cpus_per_run}
    finally:
        if started_here:
            ray.shutdown()
