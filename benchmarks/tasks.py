"""The paper's task protocol (Table II): 10 random start/goal tasks x R runs per rollout dynamics.

    python benchmarks/tasks.py [--scene scenes/franka_hearts.usda] [--device cpu|cuda]
                               [--dynamics integrator[,rmdesko,...]] [--collision auto|risk|contact|both]
                               [--tasks 10] [--runs 10] [--samples N] [--horizon H] [--steps MAX]
                               [--seed S] [--through-obstacles] [--json OUT.json] [--plot OUT.png]

Tasks are ``planner.loop.tasks.generate_tasks(scene, --tasks, seed=--seed)`` (random start and goal
configurations outside the risk contours, starts the gate certifies for holding; the paper: 10
tasks; ``--through-obstacles`` keeps only tasks whose straight end-effector path crosses an
obstacle). Each task is run ``--runs`` times
(the paper: 10) per dynamics, run r of task k with seed S + 1000 k + r (MPPI sampling, motion
noise and the audit draws all differ between runs). Every run is a ClosedLoop from the task's
start to its goal with the paper's defaults (N = 1000, H = 15, alpha_p = 10, alpha_o = 0.1,
alpha_c = 10, w_d = the scene's noise, success radius = the scene's goal radius, 400 steps)
unless ``--samples/--horizon/--steps`` are given. The collision term and the certifier are built
once and shared by all runs (they depend only on the scene, N, H and the risk budget).

One progress line per run, then one table per dynamics:
success rate; time to goal [s] (mean and median over the successful runs); path length of the end
effector [m] (mean over the successful runs, the paper's "Length"); certification failures and
fallbacks (mean per run); audit collision frequency (max and mean over runs, Monte Carlo over the
obstacles' parameters); replanning rate [Hz] (mean over runs).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import statistics
import sys
import time

from planner.commands import positive_int as _positive_int
from planner.errors import InputError, exit_with_user_errors

ROOT = pathlib.Path(__file__).resolve().parents[1]


def summarise(outcomes: list[dict]) -> dict:
    """Table II row of a list of run outcomes (see the module docstring)."""
    wins = [o for o in outcomes if o["success"]]
    ttg = [o["time_to_goal_s"] for o in wins]
    audit = [o["audit"]["collision_frequency"] for o in outcomes]
    hz = [o["replan_hz"] for o in outcomes if o["replan_hz"]]
    mean = lambda v: statistics.fmean(v) if v else None  # noqa: E731
    return {
        "runs": len(outcomes),
        "successes": len(wins),
        "success_rate": len(wins) / len(outcomes) if outcomes else None,
        "time_to_goal_mean_s": mean(ttg),
        "time_to_goal_median_s": statistics.median(ttg) if ttg else None,
        "path_length_mean_m": mean([o["path_length_m"] for o in wins]),
        "certification_failures_mean": mean([o["certification_failures"] for o in outcomes]),
        "fallbacks_mean": mean([o["fallbacks"] for o in outcomes]),
        "uncertified_fallbacks": sum(o["uncertified_fallbacks"] for o in outcomes),
        "uncertified_commands": sum(o.get("uncertified_commands", 0) for o in outcomes),
        "holds_mean": mean([o.get("holds", 0) for o in outcomes]),
        "stalls": sum(bool(o.get("stalled")) for o in outcomes),
        "stops": sum(o.get("stopped") is not None for o in outcomes),
        "tube_exits": sum(o.get("tube_exits", 0) for o in outcomes),
        "audit_collision_max": max(audit) if audit else None,
        "audit_collision_mean": mean(audit),
        "replan_hz_mean": mean(hz),
    }


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def print_table(dynamics: str, collision: str, row: dict, per_task: dict[int, list[dict]]) -> None:
    print(f"\ndynamics {dynamics}, collision cost {collision}: {row['runs']} runs over {len(per_task)} tasks")
    print("| success | TTG mean [s] | TTG median [s] | length [m] | cert. failures | holds / run | stalls "
          "| stops | tube exits | uncertified commands | audit max | audit mean | replan Hz |")  # fmt: skip
    print("|" + " --- |" * 13)
    print(
        f"| {row['successes']}/{row['runs']} ({100 * row['success_rate']:.0f} %) "
        f"| {_fmt(row['time_to_goal_mean_s'], '.2f')} | {_fmt(row['time_to_goal_median_s'], '.2f')} "
        f"| {_fmt(row['path_length_mean_m'], '.3f')} | {_fmt(row['certification_failures_mean'], '.1f')} "
        f"| {_fmt(row['holds_mean'], '.1f')} | {row['stalls']} | {row['stops']} | {row['tube_exits']} "
        f"| {row['uncertified_commands']} "
        f"| {_fmt(row['audit_collision_max'], '.3f')} | {_fmt(row['audit_collision_mean'], '.4f')} "
        f"| {_fmt(row['replan_hz_mean'], '.1f')} |"
    )
    rates = ", ".join(f"{k}: {sum(o['success'] for o in v)}/{len(v)}" for k, v in sorted(per_task.items()))
    print(f"success per task: {rates}")


def plot(path: str, results: dict[str, list[dict]], task_count: int) -> None:
    """Success rate per task (grouped bars, one colour per dynamics) and the time-to-goal
    distribution over the successful runs (box plot per dynamics)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(results)
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    width = 0.8 / max(len(names), 1)
    for i, name in enumerate(names):
        rates = [
            np.mean([r["outcome"]["success"] for r in results[name] if r["task"] == k] or [0.0])
            for k in range(task_count)
        ]
        left.bar(np.arange(task_count) + (i - (len(names) - 1) / 2) * width, 100 * np.array(rates), width,
                 label=name)  # fmt: skip
    left.set_xlabel("task")
    left.set_ylabel("success rate [%]")
    left.set_xticks(range(task_count))
    left.set_ylim(0, 105)
    left.legend(loc="lower right")
    ttg = [[r["outcome"]["time_to_goal_s"] for r in results[n] if r["outcome"]["success"]] for n in names]
    right.boxplot([v if v else [np.nan] for v in ttg], tick_labels=names)
    right.set_ylabel("time to goal [s] (successful runs)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_overrides(items: list[str]) -> dict[str, dict[str, object]]:
    """``--set COMPONENT.FIELD=VALUE`` items as {component: {field: value}} (VALUE as JSON, else
    the string); InputError names a malformed item."""
    out: dict[str, dict[str, object]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        component, dot, name = key.strip().partition(".")
        if not sep or not dot or not component or not name or "." in name:
            raise InputError(
                f"--set {item!r}: expected COMPONENT.FIELD=VALUE, e.g. select.detour_distance=0.3"
            )
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out.setdefault(component, {})[name] = value
    return out


def apply_overrides(config, overrides: dict[str, dict[str, object]]):
    """``config`` (a ClosedLoopConfig) with the ``--set`` fields replaced; the components'
    ``__post_init__`` check the values; InputError names an unknown component or field."""
    import dataclasses

    components = {f.name for f in dataclasses.fields(config)}
    for component, values in overrides.items():
        if component not in components:
            raise InputError(
                f"--set {component}.*: unknown component (expected {', '.join(sorted(components))})"
            )
        part = getattr(config, component)
        fields = {f.name for f in dataclasses.fields(part) if f.init}
        unknown = sorted(set(values) - fields)
        if unknown:
            raise InputError(
                f"--set {component}.{unknown[0]}: unknown field (expected {', '.join(sorted(fields))})"
            )
        try:
            setattr(config, component, dataclasses.replace(part, **values))
        except InputError as error:
            raise InputError(f"--set {component}: {error}") from None
        except (TypeError, ValueError) as error:  # a value of the wrong type, e.g. a string for a count
            given = ", ".join(f"{component}.{k}={v!r}" for k, v in values.items())
            raise InputError(f"--set {given}: not a valid value ({error})") from None
    return config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--device", default="cpu", help="cpu | cuda | cuda:K (default cpu)")
    parser.add_argument(
        "--dynamics", default="integrator", help="comma list of rollout models (default integrator)"
    )
    parser.add_argument("--collision", default="auto", help="auto | risk | contact | both (default auto)")
    parser.add_argument("--contact-shapes", default="links", choices=("links", "ellipsoids"))
    parser.add_argument("--tasks", type=_positive_int, default=10, help="tasks (default 10, the paper's)")
    parser.add_argument(
        "--runs", type=_positive_int, default=10, help="runs per task (default 10, the paper's)"
    )
    parser.add_argument("--samples", type=_positive_int, default=None, help="MPPI samples N (default 1000)")
    parser.add_argument("--horizon", type=_positive_int, default=None, help="MPPI horizon H (default 15)")
    parser.add_argument("--steps", type=_positive_int, default=None, help="step budget (default 400)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the task list and of the runs")
    parser.add_argument(
        "--through-obstacles",
        action="store_true",
        help="only tasks whose straight end-effector path crosses an obstacle (planner.loop.tasks)",
    )
    parser.add_argument(
        "--recovery",
        default=None,
        help="how a held arm leaves a wedge: none | persist | repel | explore | retreat | subgoal | detour | waypoint "
        "| configuration | alternate "
        "(default: SelectConfig's)",
    )
    parser.add_argument(
        "--risk-margin",
        type=float,
        default=None,
        help="fraction of Delta_o from which the risk cost counts, in [0, 1] (default: CollisionConfig's)",
    )
    parser.add_argument(
        "--only",
        default=None,
        metavar="K[,K...]",
        help="run only these task indices of the --tasks list (diagnosis of single tasks)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="COMPONENT.FIELD=VALUE",
        help="override one field of a ClosedLoopConfig component, e.g. select.detour_distance=0.3 "
        "(VALUE as JSON, else a string; repeatable; applied after the other options)",
    )
    parser.add_argument("--json", default=None, metavar="OUT", help="write every run's outcome as JSON")
    parser.add_argument("--plot", default=None, metavar="OUT.png", help="write a success / TTG figure")
    args = parser.parse_args(argv)

    import scenes
    from planner.device import resolve_device
    from planner.dynamics.learned import LEARNED_MODELS
    from planner.errors import InputError
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, CollisionConfig, DynamicsConfig, RunConfig
    from planner.loop.select import SelectConfig, StartNotHoldable, refused_outcome
    from planner.loop.tasks import generate_tasks
    from planner.mpc.mppi import MPPIConfig

    try:
        dynamics = [d.strip() for d in args.dynamics.split(",") if d.strip()]
        for name in dynamics:
            if name not in ("integrator", "newton", *LEARNED_MODELS):
                raise InputError(
                    f"--dynamics {name!r}: expected integrator, newton or {', '.join(LEARNED_MODELS)}"
                )
        if not dynamics:
            raise InputError("--dynamics: expected at least one rollout model")
        device = resolve_device(args.device)
        collision_options = {} if args.risk_margin is None else {"risk_margin": args.risk_margin}
        collision = CollisionConfig(term=args.collision, **collision_options).resolved(device)
        only = None
        if args.only is not None:
            try:
                only = {int(k) for k in args.only.split(",") if k.strip()}
            except ValueError:
                raise InputError(f"--only {args.only!r}: expected task indices, e.g. 0,3") from None
            bad = sorted(k for k in only if not 0 <= k < args.tasks)
            if bad or not only:
                raise InputError(f"--only {args.only!r}: expected indices in 0..{args.tasks - 1}")
        overrides = parse_overrides(args.set)
        scene = scenes.load(args.scene)
    except (InputError, ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2

    def config(name: str, seed: int) -> ClosedLoopConfig:
        sizes = {field: value for field, value in (("sample_count", args.samples), ("horizon", args.horizon))
                 if value is not None}  # fmt: skip
        out = ClosedLoopConfig(
            mppi=MPPIConfig(**sizes),
            dynamics=DynamicsConfig(backend=name),
            collision=CollisionConfig(
                term=args.collision, contact_shapes=args.contact_shapes, **collision_options
            ),
            select=SelectConfig() if args.recovery is None else SelectConfig(recovery=args.recovery),
            run=RunConfig(max_steps=args.steps or RunConfig.max_steps),
        )
        return apply_overrides(out, overrides).seeded(seed)

    import torch

    hardware = torch.cuda.get_device_name(0) if device.startswith("cuda") else platform.processor() or "cpu"
    try:
        probe = config(dynamics[0], args.seed)
    except InputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    # a start the loop would refuse (not certifiable for holding) is redrawn by the gate's own hold
    # check (planner/loop/tasks.py); this first loop's collision term and certifier serve every run
    first = ClosedLoop(scene, probe, device=device)
    shared: dict = {"contact": first.contact}
    if first.gate is not None:
        shared["certify"] = first.gate.certify
    try:
        tasks = generate_tasks(scene, args.tasks, seed=args.seed, through_obstacles=args.through_obstacles,
                               max_draws=200_000, holdable=None if first.gate is None else first.selector.holdable)  # fmt: skip
    except InputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(
        f"scene {pathlib.Path(args.scene).name}, {len(tasks)} tasks x {args.runs} runs, dynamics {', '.join(dynamics)}, "
        f"collision cost {collision} (--collision {args.collision}), N = {probe.mppi.sample_count}, "
        f"H = {probe.mppi.horizon}, {probe.run.max_steps} steps, device {device} ({hardware})",
        flush=True,
    )
    results: dict[str, list[dict]] = {}
    for name in dynamics:
        results[name] = []
        for task in tasks:
            if only is not None and task.index not in only:
                continue
            for run in range(args.runs):
                seed = args.seed + 1000 * task.index + run
                wall = time.perf_counter()
                loop = ClosedLoop(scene, config(name, seed), device=device, start=task.start,
                                  goal=task.goal_position, **shared)  # fmt: skip
                try:
                    outcome = loop.run().outcome
                except StartNotHoldable as refusal:  # counted as a stop, not a crash of the table
                    outcome = refused_outcome(str(refusal))
                wall = time.perf_counter() - wall
                results[name].append({"dynamics": name, "task": task.index, "run": run, "seed": seed,
                                      "outcome": outcome})  # fmt: skip
                print(
                    f"{name} task {task.index} run {run} (seed {seed}): "
                    f"{'reached' if outcome['success'] else 'FAILED '} in {outcome['steps']} steps, "
                    f"TTG {_fmt(outcome['time_to_goal_s'], '.2f')} s, path {outcome['path_length_m']:.3f} m, "
                    f"cert. failures {outcome['certification_failures']}, holds {outcome['holds']}, "
                    f"tube exits {outcome['tube_exits']}, uncertified {outcome['uncertified_commands']}, "
                    f"{'stalled, ' if outcome['stalled'] else ''}"
                    f"{'STOPPED (' + outcome['stopped'] + '), ' if outcome['stopped'] else ''}"
                    f"audit {outcome['audit']['collision_frequency']:.3f}, {_fmt(outcome['replan_hz'], '.1f')} Hz, "
                    f"{wall:.1f} s wall",
                    flush=True,
                )
    summary = {}
    for name, runs in results.items():
        per_task: dict[int, list[dict]] = {}
        for r in runs:
            per_task.setdefault(r["task"], []).append(r["outcome"])
        summary[name] = summarise([r["outcome"] for r in runs])
        print_table(name, collision, summary[name], per_task)
    if args.json:
        document = {
            "scene": str(args.scene),
            "device": device,
            "hardware": hardware,
            "collision": collision,
            "samples": probe.mppi.sample_count,
            "horizon": probe.mppi.horizon,
            "max_steps": probe.run.max_steps,
            "seed": args.seed,
            "risk_margin": probe.collision.risk_margin,
            "overrides": overrides,
            "only": None if only is None else sorted(only),
            "tasks": [t.to_dict() for t in tasks],
            "summary": summary,
            "runs": [r for runs in results.values() for r in runs],
        }
        pathlib.Path(args.json).write_text(json.dumps(document, indent=1))
        print(f"\nruns: {args.json}")
    if args.plot:
        plot(args.plot, results, len(tasks))
        print(f"figure: {args.plot}")
    return 0


if __name__ == "__main__":
    exit_with_user_errors(main)
