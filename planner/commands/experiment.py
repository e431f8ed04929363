"""``riskmppi experiment SPEC``: run a declared grid of closed-loop runs (planner/experiments/spec.py).

    riskmppi experiment experiments/specs/table2.toml [--results FILE.jsonl] [--device D]
                        [--serial | --address ADDR] [--workers K] [--cpus C] [--gpus-per-run F]
                        [--threads T] [--dynamics A,B] [--task-sets S,T] [--where NAME=VALUE ...]
                        [--runs R] [--limit K] [--shard I/N] [--skip DONE.jsonl ...]
                        [--reuse OTHER.jsonl ... [--reuse-only]] [--dry-run]
                        [--replay ID ... --out DIR]
    riskmppi experiment report RESULTS.jsonl... [--out docs/experiments.md] [--figures docs]
    riskmppi experiment merge INTO.jsonl SHARD.jsonl...

Runs append to ``--results`` (default ``experiments/results/<spec name>.jsonl``) as they finish;
a rerun skips the runs already there. ``--dynamics`` / ``--task-sets`` / ``--where`` / ``--runs`` /
``--limit`` run part of the grid (``--where samples=200``: only the runs of that value of a swept
parameter; VALUE as JSON, else a string, e.g. ``--where 'cost_weights=[10, 0.1]'``; repeat it for
more values or parameters) (the run ids do not change, so parts add up to the whole): ``--runs 1`` runs
the first run of every task, a breadth-first slice of a grid too large for one session. Without ``--serial`` the runs
go to Ray (a local cluster, or ``--address``'s; planner/experiments/pool.py); without the ``ray``
package they run serially, with the same results.
``--shard I/N`` runs the I-th of N interleaved parts of the grid (runs whose position in the grid
is I mod N), for N processes on one machine without Ray, each with its own ``--results``;
``--skip`` names more results files whose runs count as done (e.g. the committed one, while the
shards write elsewhere). ``--reuse OTHER.jsonl`` copies another experiment's records of runs of
this grid (the same id and task: the same closed-loop run, e.g. Table III's N(0.2, 0.2) row is
Table II's RM-DeSKO row) into ``--results``, marked ``reused_from``, instead of running them again (``--reuse-only``: and run nothing else). ``report`` writes the markdown report and its figures from any number
of results files. ``merge`` appends to INTO the shards' records it lacks (a run executed twice at
one commit on one machine is kept once; the two are compared, and a disagreement beyond timings
is printed: planner/experiments/spec.py's ``merge_results``).
``--replay ID`` runs a run of the grid again by its id (a results record's ``id``, e.g. a failure
in the report) and writes its arrays to ``DIR/ID.npz`` + ``DIR/ID.json`` for ``riskmppi view``;
nothing is appended to the results, and the replay's outcome is compared with the run's records in
``--results`` and ``--skip`` files (the same on the same machine and commit: common random
numbers; another machine or commit may differ).
Exit status: 0 when every run finished, 1 if some run raised (the others are kept), 2 for bad input.
"""

from __future__ import annotations

import contextlib
import functools
import os
import pathlib
import sys
import threading
import time

from planner.commands import non_negative_int, positive_seconds
from planner.commands import positive_int as _positive_int
from planner.errors import InputError, RunInterrupted

HELP = "run an experiment grid from a spec file (Tables II-V, UR5e), `report RESULTS...` or `merge INTO SHARDS...`"


def add_arguments(parser) -> None:
    parser.add_argument("target", nargs="+", metavar="SPEC | report RESULTS... | merge INTO SHARDS...",
                        help="a spec file (.toml / .json), or 'report' and results files, or 'merge', the "
                        "results file to append to and the shards' files")  # fmt: skip
    parser.add_argument(
        "--results", default=None, help="results file (default experiments/results/<name>.jsonl)"
    )
    parser.add_argument("--device", default=None, help="cpu | cuda | cuda:K | auto (default: the spec's)")
    parser.add_argument("--serial", action="store_true", help="run in this process, without Ray")
    parser.add_argument("--address", default=None, help="join this Ray cluster (auto or host:port)")
    parser.add_argument("--workers", type=_positive_int, default=None, help="at most this many Ray workers")
    parser.add_argument("--cpus", type=_positive_int, default=None, help="CPUs of a local Ray (default all)")
    parser.add_argument(
        "--gpus-per-run", type=float, default=None, help="Ray: share of a GPU per run (default: the spec's)"
    )
    parser.add_argument("--threads", type=_positive_int, default=None, help="torch threads per run")
    parser.add_argument("--dynamics", default=None, help="run only these of the spec's dynamics (comma list)")
    parser.add_argument(
        "--task-sets", default=None, help="run only these of the spec's task sets (comma list)"
    )
    parser.add_argument(
        "--where", action="append", default=[], metavar="NAME=VALUE",
        help="run only the runs whose parameter NAME has VALUE (JSON, else a string; repeatable: values of "
        "one NAME add up, NAMEs narrow)",
    )  # fmt: skip
    parser.add_argument(
        "--runs", type=_positive_int, default=None,
        help="run only the first R runs of each task (default: all of the spec's)",
    )  # fmt: skip
    parser.add_argument(
        "--limit", type=_positive_int, default=None, help="run at most this many pending runs"
    )
    parser.add_argument(
        "--shard", type=_shard, default=None, metavar="I/N",
        help="run only part I of N of the grid (runs at positions I mod N; N processes without Ray)",
    )  # fmt: skip
    parser.add_argument(
        "--deadline", type=positive_seconds, default=None, metavar="SECONDS",
        help="serial: start a run only where it is likely to end within SECONDS of this command's start "
        "(its expected wall: the median of recorded runs like it on this kind of machine; unknown: started); "
        "the others are left for a later call",
    )  # fmt: skip
    parser.add_argument(
        "--checkpoints", default=None, metavar="DIR",
        help="serial: save each run's state in DIR/ID.pt every --checkpoint-every steps and, on SIGTERM, at the "
        "end of the step in progress; a later call goes on from there (runs with a checkpoint first) and "
        "deletes the file when the run ends",
    )  # fmt: skip
    parser.add_argument(
        "--checkpoint-every", type=non_negative_int, default=None, metavar="STEPS",
        help="--checkpoints: steps between the periodic saves (default 10; 0: only on SIGTERM)",
    )  # fmt: skip
    parser.add_argument(
        "--shard-pending", type=_shard, default=None, metavar="I/N",
        help="run only part I of N of the runs still pending (with --deadline: of them longest expected first), "
        "so that N processes share what is left evenly; every process must see the same finished runs "
        "(the same --skip files, its own --results among them), or they run some runs twice",
    )  # fmt: skip
    parser.add_argument(
        "--skip", action="append", default=[], metavar="DONE.jsonl",
        help="a results file whose runs count as done too (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--reuse", action="append", default=[], metavar="OTHER.jsonl",
        help="another experiment's results file: its records of runs of this grid (same id and task) are "
        "copied into --results as this experiment's (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--reuse-only", action="store_true", help="copy what --reuse finds and run nothing else"
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="list the grid and what is pending; run nothing"
    )
    parser.add_argument(
        "--replay", action="append", default=[], metavar="ID",
        help="run this run of the grid again (its record's id; repeatable) and write its arrays to --out "
        "for `riskmppi view`; compared with its records, never appended",
    )  # fmt: skip
    parser.add_argument(
        "--out", default=None, help="report: markdown file to write (default docs/experiments.md); "
        "--replay: the folder of the replays' RUN.npz / RUN.json",
    )  # fmt: skip
    parser.add_argument("--figures", default=None, help="report: folder of the PNGs (default: beside --out)")


def _shard(text: str) -> tuple[int, int]:
    """``I/N`` -> (I, N) with 0 <= I < N; argparse reports the ValueError's message."""
    import argparse

    index, sep, count = str(text).partition("/")
    try:
        i, n = int(index), int(count)
    except ValueError:
        i, n = -1, 0
    if not sep or n < 1 or not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"{text!r}: expected I/N with 0 <= I < N, e.g. 0/4")
    return i, n


def _key(value) -> str:
    import json

    return json.dumps(value, sort_keys=True)


def _where_keys(spec, conditions: list[str]) -> dict[str, set[str]]:
    """``--where``'s conditions: parameter NAME -> the keys of its wanted values (values of one
    NAME are alternatives); an InputError names an unknown parameter or value."""
    import json

    wanted: dict[str, set[str]] = {}
    for text in conditions:
        name, sep, raw = str(text).partition("=")
        name, raw = name.strip(), raw.strip()
        if not sep or not name or not raw:
            raise InputError(f"--where {text!r}: expected NAME=VALUE, e.g. samples=200")
        if name not in spec.parameters:
            raise InputError(f"--where {text!r}: the spec's parameters are {', '.join(spec.parameters)}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        values = {_key(v) for v in spec.parameters[name]}
        if _key(value) not in values:
            choices = "; ".join(json.dumps(v) for v in spec.parameters[name])
            raise InputError(f"--where {text!r}: {name} takes {choices} in this spec")
        wanted.setdefault(name, set()).add(_key(value))
    return wanted


def _where(grid: list[dict], spec, conditions: list[str]) -> list[dict]:
    """The runs of ``grid`` whose parameters meet every ``NAME=VALUE`` of ``conditions``."""
    wanted = _where_keys(spec, conditions)
    return [r for r in grid if all(_key(r["parameters"][n]) in keys for n, keys in wanted.items())]


def run(args) -> int:
    if args.target[0] == "report":
        return _report(args)
    if args.target[0] == "merge":
        return _merge(args)
    if len(args.target) != 1:
        raise InputError(f"expected one spec file, got {len(args.target)} ({' '.join(args.target)})")
    return _experiment(args)


def _report(args) -> int:
    from planner.experiments.report import write_report

    if len(args.target) < 2:
        raise InputError("report: expected one or more results files")
    out = args.out or "docs/experiments.md"
    figures = write_report(args.target[1:], out, args.figures)
    print(f"wrote {out}" + (f" and {len(figures)} figures" if figures else ""))
    return 0


def _merge(args) -> int:
    from planner.experiments.spec import merge_results

    if len(args.target) < 3:
        raise InputError("merge: expected the results file to append to and one or more shard files")
    into, sources = args.target[1], args.target[2:]
    summary = merge_results(into, sources)
    for source, counts in summary["sources"].items():
        print(
            f"{source}: {counts['records']} records, {counts['added']} new, {counts['duplicates']} already held"
        )
    for run_id, source, fields in summary["disagreements"]:
        print(f"warning: run {run_id} in {source} disagrees with the record kept in {', '.join(fields)}",
              file=sys.stderr)  # fmt: skip
    agreed = summary["duplicates"] - len(summary["disagreements"])
    drift = f", numbers within {summary['drift']:.1e} relative" if summary["drift"] else ""
    print(f"{summary['added']} records appended to {into}; {summary['duplicates']} duplicates dropped "
          f"({agreed} with the same outcome{drift}; {len(summary['disagreements'])} disagreeing)"
          + (f"; {summary['attempts']} cut-off runs noted beside it" if summary["attempts"] else ""))  # fmt: skip
    return 0


def _replay(args, grid: list[dict], records: list[dict]) -> int:
    """``--replay ID...``: those runs of ``grid`` again, each written to ``--out``/ID.npz + .json and
    compared with its latest record among ``records``; nothing appended."""
    from planner.experiments.spec import (
        DRIFT_RTOL,
        execute_run,
        machine_kind,
        outcome_differences,
        unreported_fields,
    )

    if not args.out:
        raise InputError("--replay needs --out DIR (the folder for the replays' RUN.npz / RUN.json)")
    out = pathlib.Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: not a folder")
    by_id = {r["id"]: r for r in grid}
    unknown = [i for i in args.replay if i not in by_id]
    if unknown:
        raise InputError(f"--replay {', '.join(unknown)}: not a run of this grid (with its filters; "
                         f"--dry-run lists it, a results record's 'id' names one)")  # fmt: skip
    cache: dict = {}
    for run_id in dict.fromkeys(args.replay):
        run = by_id[run_id]
        record = execute_run(run, cache, threads=args.threads, out=out / run_id)
        o = record["outcome"]
        # the latest record of this run, from this kind of machine where there is one (a GPU's
        # record of it used another collision term than a CPU replay)
        mine = [r for r in records if r["id"] == run_id]
        same = [r for r in mine if machine_kind(r) == machine_kind(record)] or mine
        recorded = max(same, key=lambda r: str(r.get("finished_utc", "")), default=None)
        print(f"{run_id} ({run['dynamics']} {run['task_set']} task {run['task']} run {run['run']}): "
              f"{'reached' if o['success'] else 'FAILED'} in {o['steps']} steps, "
              f"{o['uncertified_commands']} uncertified, audit {o['audit']['collision_frequency']:.4f}; {out / run_id}.json "
              f"(riskmppi view {out / run_id}.json)")  # fmt: skip
        if recorded is None:
            print("  no record of this run in the results files given")
            continue
        where = f"{recorded.get('commit', '?')[:10]} on {recorded.get('card') or recorded.get('device')}"
        differs = outcome_differences(recorded, record)
        large = sorted(k for k, d in differs.items() if d > DRIFT_RTOL)
        unreported = unreported_fields(recorded, record)
        if unreported:
            where += f"; not compared, reported by one of the two only: {', '.join(unreported)}"
        if large:
            before = recorded["outcome"]
            plain = [
                k
                for k in large
                if not isinstance(before.get(k), dict | list) and not isinstance(o.get(k), dict | list)
            ]
            changes = "; ".join(f"{k} {before.get(k)!r} -> {o.get(k)!r}" for k in plain[:6])
            print(
                f"  differs from the record ({where}) in {', '.join(large)}"
                + (f": {changes}" if changes else "")
            )
            if machine_kind(record) == "CPU" and recorded.get("cpu_isa") != record.get("cpu_isa"):
                print(f"  the record ran on {recorded.get('cpu_isa') or 'unrecorded'} vector units, this replay on "
                      f"{record.get('cpu_isa')}: their float rounding differs (~1e-6 rad after 30-80 steps), and a "
                      "closed loop can then take another path")  # fmt: skip
        else:
            drift = f" (numbers within {max(differs.values()):.1e} relative)" if differs else ""
            print(f"  the same outcome as the record ({where}){drift}")
    return 0


def _resolve_device(name: str, address: str | None) -> str:
    from planner.device import resolve_device

    name = (name or "auto").strip().lower()
    if address and name.startswith("cuda"):
        return "cuda:0" if name == "cuda" else name  # the cluster's workers have the cards, not this driver
    if name == "auto":
        import warp as wp

        import kernels

        kernels.init_warp()
        name = "cuda" if wp.get_cuda_device_count() > 0 else "cpu"
    return resolve_device(name)


def _shown(path: pathlib.Path) -> str:
    """A path as the user would write it: relative to the working folder where it is inside it."""
    try:
        return str(path.resolve().relative_to(pathlib.Path.cwd().resolve()))
    except ValueError:
        return str(path)


@contextlib.contextmanager
def _record_cut_off_runs(results, env: dict, shards: int, on_ray: bool = False):
    """Yields ``in_flight``, {run id: its start, ``time.monotonic()``} of the runs in flight (the
    runners' ``on_start`` adds a run, ``on_result`` takes it out); meanwhile a SIGTERM handler
    (``timeout``'s signal: a device call's limit) writes each, with how long it had run, beside
    ``results`` (``attempts_path``) and exits 143. ``env``: the runs' ``environment``; ``shards``:
    how many processes share the machine (on Ray: set to the worker count as runs go out,
    ``in_flight.shards``). A later ``--deadline`` then holds such a run back where it cannot end in
    the time left (``WallEstimate``). Serial runs end the step in progress and save their
    checkpoint first; on Ray (``on_ray``) the handler only sets ``in_flight.stop``, and the driver
    loop (``run_ray``'s ``stop``) calls ``in_flight.note``, shuts its local cluster down and returns
    128 + signum. The handler before is put back on leaving."""
    import signal
    from datetime import UTC, datetime

    from planner.experiments.spec import append_result, attempts_path, machine_kind
    from planner.loop import checkpoint as checkpoints

    in_flight = _InFlight(shards)

    def note(signum: int, checkpoint_step: int | None) -> None:
        utc = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        for run_id, t0 in list(in_flight.items()):
            entry = {"id": run_id, "after_s": round(time.monotonic() - t0, 1), "shards": in_flight.shards,
                     "machine": machine_kind(env), "commit": env.get("commit"), "utc": utc}  # fmt: skip
            if checkpoint_step is not None:
                entry["checkpoint_step"] = checkpoint_step
            append_result(attempts_path(results), entry)
            kept = "" if checkpoint_step is None else f", saved before step {checkpoint_step}"
            print(f"cut off (signal {signum}) after {entry['after_s']:.0f} s of run {run_id}{kept}: "
                  f"noted in {attempts_path(results)}", flush=True)  # fmt: skip
        in_flight.clear()
        sys.stdout.flush()

    device = str(env.get("device", "cpu"))

    def leave(signum: int) -> None:
        # no GPU work in flight when the process goes: under MPS, shards that exited at once with
        # kernels running took the shards still finishing their step down with them (CUDA error
        # 700 at the limit in all three calls of 2026-12-24; docs/benchmarks.md)
        _drain_device(device)
        os._exit(128 + signum)

    def hard_stop(signum: int) -> None:
        checkpoint = checkpoints.current()
        note(signum, None if checkpoint is None else checkpoint.saved_step)
        leave(signum)

    def on_term(signum, frame) -> None:
        if on_ray:  # the workers' runs are lost whole (no checkpoints on Ray): the driver stops
            # sending, notes the runs in flight, shuts Ray down and exits 128 + signum (run_ray's
            # stop). Nothing is raised here: Ray turns an exception of a signal handler into an
            # exit of its own
            in_flight.stop = signum
            return
        checkpoint = checkpoints.current()
        if checkpoint is None or checkpoint.stop_requested:  # nothing to save (or asked twice): now
            hard_stop(signum)
        # the run saves at the end of the step in progress and raises RunInterrupted (below); a
        # step that does not end in STOP_GRACE_S leaves the last periodic save
        checkpoint.request_stop()
        timer = threading.Timer(STOP_GRACE_S, hard_stop, args=(signum,))
        timer.daemon = True
        timer.start()

    in_flight.note = note
    before = signal.signal(signal.SIGTERM, on_term)
    try:
        yield in_flight
    except RunInterrupted as stop:
        note(signal.SIGTERM, stop.step)
        leave(signal.SIGTERM)
    finally:
        signal.signal(signal.SIGTERM, before)


class _InFlight(dict):
    """{run id: start time} of the runs in flight; ``shards``: the processes sharing the machine;
    ``stop``: the signal a Ray driver was asked to stop by (0: none); ``note(signum, step)``: writes
    the runs in flight to the attempts file (set by ``_record_cut_off_runs``)."""

    def __init__(self, shards: int):
        super().__init__()
        self.shards, self.stop = shards, 0


#: after a SIGTERM, how long the step in progress may take to end and save (then: exit, the last
#: periodic checkpoint kept); a Table V step takes 0.4-3 s on a shared H200
STOP_GRACE_S = 10.0
#: --checkpoints with --deadline: a run is started while this much time is left (a cut-off
#: costs only the steps since the last save and the set-up, not the run)
RESUMABLE_START_S = 30.0


def _drain_device(device: str) -> None:
    """Before the process exits: no GPU work in flight when it goes. On 2026-12-24 the CUDA
    faults that MPS spread over most shards came, in all three calls, at the limit's SIGTERM:
    shards between two runs exited at once, kernels still running, while the shards with a
    checkpoint went on to the end of their step (docs/benchmarks.md). A CUDA error already
    raised is reported in one line, not raised again."""
    from planner.timing import synchronize

    try:
        synchronize(device)
    except RuntimeError as exc:
        print(f"CUDA synchronize before exit: {str(exc).splitlines()[0]}", file=sys.stderr, flush=True)


def _check_checkpoint_options(args, ray_available) -> None:
    """--checkpoints and --checkpoint-every as given, before anything is read or run."""
    folder = args.checkpoints
    if folder is None:
        if args.checkpoint_every is not None:
            raise InputError("--checkpoint-every: needs --checkpoints DIR")
        return
    if not str(folder).strip():
        raise InputError("--checkpoints: an empty path (name the folder of the run checkpoints)")
    if not args.serial and ray_available():
        raise InputError(
            "--checkpoints: serial runs only (add --serial; --shard-pending I/N splits the runs over processes)"
        )
    if pathlib.Path(folder).exists() and not pathlib.Path(folder).is_dir():
        raise InputError(f"--checkpoints {folder}: not a folder")


def _check_checkpoints(folder, pending: list[dict], run_environment, make: bool) -> set[str]:
    """The ids of the pending runs with a checkpoint in ``folder``, each file read and checked
    before any run starts (an unreadable one or one of another run: InputError naming it, so
    nothing runs and nothing is overwritten). ``make``: create the folder (its path checked
    now, not at the first save). Says how many files there are of no pending run."""
    from planner.experiments.spec import CHECKPOINT_EVERY, checkpoint_path, run_checkpoint

    folder = pathlib.Path(folder)
    if make:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(
                f"--checkpoints {folder}: cannot make the folder ({exc.strerror or exc})"
            ) from None
    resumable = set()
    for run in pending:
        if checkpoint_path(folder, run["id"]).is_file():
            run_checkpoint({**run, "checkpoints": str(folder), "checkpoint_every": CHECKPOINT_EVERY},
                           run_environment())  # fmt: skip
            resumable.add(run["id"])
    if folder.is_dir():
        ids = {r["id"] for r in pending}
        stray = [p for p in folder.glob("*.pt") if p.stem not in ids]
        aside = list(folder.glob("*.pt.raised"))
        if stray or aside:
            parts = [f"{len(stray)} of no pending run (finished, or of another grid)"] if stray else []
            parts += [f"{len(aside)} set aside after their run raised (ID.pt.raised)"] if aside else []
            print(f"checkpoints in {folder}: {'; '.join(parts)}; left as they are", flush=True)
    return resumable


def _experiment(args) -> int:
    import scenes
    from planner.experiments.pool import Progress, ray_available, run_ray, run_serial
    from planner.experiments.spec import (
        CHECKPOINT_EVERY,
        append_result,
        check_weights,
        environment,
        expand_runs,
        load_spec,
        make_tasks,
        pending_runs,
        read_attempts,
        read_results,
        reused_records,
        same_task,
    )
    from scenes.robots import load_scene_robot

    started = time.monotonic()  # --deadline counts from here
    spec = load_spec(args.target[0])
    if args.address and args.serial:
        raise InputError("--address and --serial exclude each other")
    if args.shard and args.shard_pending:
        raise InputError("--shard and --shard-pending exclude each other")
    if args.deadline is not None and not args.serial and ray_available():
        raise InputError(
            "--deadline: serial runs only (add --serial; --shard-pending I/N splits the runs over processes)"
        )
    _check_checkpoint_options(args, ray_available)
    if args.reuse_only and not args.reuse and not spec.reuse:
        raise InputError("--reuse-only needs --reuse OTHER.jsonl (or the spec's reuse)")
    device = _resolve_device(args.device or spec.device, args.address)
    results = pathlib.Path(args.results or pathlib.Path("experiments") / "results" / f"{spec.name}.jsonl")
    scene = scenes.load(spec.scene_path)
    check_weights(spec, load_scene_robot(scene, check_geometry=False))
    _where_keys(spec, args.where)  # a bad --where is refused before the tasks are drawn
    t0 = time.perf_counter()
    # the starts' hold check runs here: on the run device, or on the CPU for a cluster's driver
    tasks = make_tasks(spec, scene, "cpu" if args.address else device)
    print(f"experiment {spec.name}{f' ({spec.label})' if spec.label else ''}: {spec.scene_path.name}, "
          f"tasks {', '.join(f'{k} {len(v)}' for k, v in tasks.items())} ({time.perf_counter() - t0:.1f} s), "
          f"dynamics {', '.join(spec.dynamics)}, {spec.runs} runs per task, device {device}", flush=True)  # fmt: skip
    grid = expand_runs(spec, tasks, device)
    for option, field, allowed in (
        ("dynamics", "dynamics", spec.dynamics),
        ("task_sets", "task_set", spec.task_sets),
    ):
        chosen = getattr(args, option)
        if chosen:
            names = [n.strip() for n in chosen.split(",") if n.strip()]
            unknown = [n for n in names if n not in allowed]
            if unknown or not names:
                raise InputError(
                    f"--{option.replace('_', '-')} {chosen!r}: the spec has {', '.join(allowed)}"
                )
            grid = [r for r in grid if r[field] in names]
    grid = _where(grid, spec, args.where)
    if args.runs:
        grid = [r for r in grid if r["run"] < args.runs]
    if args.shard:
        grid = grid[args.shard[0] :: args.shard[1]]
    records = read_results(results)
    attempts = read_attempts(results)  # the runs a time limit cut off (beside each file)
    # each file once: a shard handed its own --results as a --skip too (gpu_session.sh passes
    # every shard's) weighed its records double in --deadline's estimates, ordered the pending
    # runs unlike the other shards and dealt some runs to two of them
    read = {pathlib.Path(results).resolve()}
    for path in args.skip:
        if not pathlib.Path(path).is_file():
            raise InputError(f"--skip {path}: no such results file")
        if (resolved := pathlib.Path(path).resolve()) in read:
            continue
        read.add(resolved)
        records += read_results(path)
        attempts += read_attempts(path)
    if args.replay:
        return _replay(args, grid, records)
    # a record of the same id but another task (a task list drawn before the starts' hold check)
    # is not a finished run: it is rerun
    # the split ignores reused copies: a peer shard writes its own as it starts, and one that
    # read them would deal the rest otherwise (two shards taking one run); every shard derives
    # them from the same sources below, and a copy already held is not written again
    held_copies = [r for r in records if "reused_from" in r]
    pending = pending_runs(grid, [r for r in records if "reused_from" not in r])
    estimate = None
    shards = args.shard_pending[1] if args.shard_pending else 1  # processes sharing the machine
    run_environment = functools.cache(lambda: environment(device))  # git and versions: once
    if args.deadline is not None:
        from planner.experiments.spec import WallEstimate, machine_kind

        estimate = WallEstimate(records, machine_kind(run_environment()), attempts, shards)
        pending = estimate.longest_first(pending)
    already = len(grid) - len(pending_runs(pending, held_copies))  # held copies are runs done
    resumable: set[str] = set()
    if args.checkpoints is not None:  # runs with a checkpoint first, dealt evenly over the shards
        resumable = _check_checkpoints(args.checkpoints, pending, run_environment, not args.dry_run)
        pending = sorted(pending, key=lambda r: r["id"] not in resumable)
    if args.shard_pending:
        pending = pending[args.shard_pending[0] :: args.shard_pending[1]]
    for path in args.reuse:
        if not pathlib.Path(path).is_file():
            raise InputError(f"--reuse {path}: no such results file")
    sources = [*args.reuse, *(_shown(p) for p in spec.reuse_paths())]
    copies = reused_records(pending, {str(path): read_results(path) for path in sources}, spec)
    held = {r["id"]: r for r in held_copies}
    fresh = [c for c in copies if c["id"] not in held or not same_task(held[c["id"]], c)]
    if not args.dry_run:
        for record in fresh:
            append_result(results, record)
    records += fresh
    pending = pending_runs(pending_runs(pending, copies), held_copies)
    reused = len(fresh)
    finished = {r["id"] for r in records}
    stale = sum(r["id"] in finished for r in pending)
    if args.limit:
        pending = pending[: args.limit]
    use_ray = not args.serial and ray_available()
    if args.address and not ray_available():
        raise InputError("--address: the ray package is not installed (pip install ray, or use --serial)")
    deferred: list[dict] = []
    mode = "ray" + (f" at {args.address}" if args.address else " (local)") if use_ray else "serial"
    where = ", ".join(map(str, [results, *args.skip]))
    part = f" (part {args.shard[0]} of {args.shard[1]})" if args.shard else ""
    if args.shard_pending:
        part = f" (part {args.shard_pending[0]} of {args.shard_pending[1]} of the pending runs)"
    shared = (
        f", {reused} {'to reuse' if args.dry_run else 'reused'} from {', '.join(sources)}" if sources else ""
    )
    print(f"{len(grid)} runs in the grid{part}, {already} already in "
          f"{where}{f' ({stale} of another task list, rerun)' if stale else ''}{shared}, {len(pending)} to run ({mode}"
          f"{'' if use_ray or args.serial else '; ray is not installed'})", flush=True)  # fmt: skip
    if resumable:
        held = sum(r["id"] in resumable for r in pending)
        print(f"{held} of them go on from a checkpoint in {args.checkpoints} (files checked)", flush=True)
    if args.dry_run or args.reuse_only or not pending:
        return 0
    if args.checkpoints is not None:
        every = CHECKPOINT_EVERY if args.checkpoint_every is None else args.checkpoint_every
        pending = [{**r, "checkpoints": str(args.checkpoints), "checkpoint_every": every} for r in pending]
    varied = tuple(k for k, values in spec.parameters.items() if len(values) > 1)
    progress = Progress(len(pending), shown=varied)
    errors: list[dict] = []

    def on_result(record: dict) -> None:
        if "error" in record:
            errors.append(record)
            print(record["error"], file=sys.stderr, flush=True)
        else:
            append_result(results, record)
            if estimate is not None:  # --deadline: this run's wall informs the next estimates
                estimate.add(record)
        progress.update(record)

    if use_ray:
        share = spec.gpus_per_run if args.gpus_per_run is None else args.gpus_per_run
        if not 0 < share <= 1:
            raise InputError(f"--gpus-per-run {share}: expected a share of one GPU in (0, 1]")
        with _record_cut_off_runs(results, run_environment(), shards, on_ray=True) as in_flight:

            def sent(run: dict, workers: int) -> None:
                in_flight[run["id"]], in_flight.shards = time.monotonic(), workers

            def came_back(record: dict) -> None:
                on_result(record)
                in_flight.pop(record["id"], None)

            def stopped() -> bool:  # after a SIGTERM: the runs in flight noted before Ray goes
                if in_flight.stop:
                    in_flight.note(in_flight.stop, None)
                return bool(in_flight.stop)

            info = run_ray(pending, came_back, address=args.address, gpus_per_run=share,
                           cpus_per_run=spec.cpus_per_run, workers=args.workers, num_cpus=args.cpus,
                           threads=args.threads, on_start=sent, stop=stopped)  # fmt: skip
            if in_flight.stop:
                return 128 + in_flight.stop
        print(f"ray: {info['workers']} workers ({info.get('gpus_per_worker', 0)} GPU, "
              f"{info.get('cpus_per_worker', 0)} CPU each)")  # fmt: skip
    else:
        deadline = None if args.deadline is None else started + args.deadline
        with _record_cut_off_runs(results, run_environment(), shards) as in_flight:

            def started_run(run: dict) -> None:
                in_flight[run["id"]] = time.monotonic()

            def finished_run(record: dict) -> None:
                in_flight.clear()  # recorded (or raised): no longer in flight
                on_result(record)

            start_estimate = estimate
            if args.checkpoints is not None and estimate is not None:
                start_estimate = lambda run: RESUMABLE_START_S  # noqa: E731 - a cut-off keeps the run
            deferred = run_serial(pending, finished_run, threads=args.threads, deadline=deadline,
                                  estimate=start_estimate, on_start=started_run)  # fmt: skip
            _drain_device(device)
    print(
        f"{progress.done - len(errors)} runs appended to {results}; {progress.successes} reached the goal"
        + (f"; {len(errors)} runs raised (not recorded: a rerun retries them)" if errors else "")
        + (
            f"; {len(deferred)} left for a later call (--deadline {args.deadline:g} s: not likely to end "
            "in the time left)"
            if deferred
            else ""
        )  # fmt: skip
    )
    return 1 if errors else 0
