"""Replanning rate and milliseconds per stage of the risk-bounded MPPI step (Algorithm 1).

    python benchmarks/plan.py [--device cpu|cuda] [--scene scenes/franka_hearts.usda] [--no-risk-cost]
                              [--collision auto|risk|contact|both] [--risk-field grid|exact]
                              [--samples 200,500,1000] [--horizon 15] [--steps 10] [--dynamics integrator]

For each N: a ClosedLoop on the scene (gate on, collision term ``--collision``: auto = the Newton
contact force on CUDA, the risk-contour cost on the CPU) is built and warmed up
(kernels compiled, 2 steps); then ``--steps`` control steps are timed. Columns:

- sample / rollout / cost / update: one MPPI iteration split into its parts, timed after the
  run from the state it ended in (median over ``--steps`` iterations, CUDA synchronised around
  each part; the cost includes the Warp FK and the collision
  term: risk of the inflated link ellipsoids and/or Newton contact forces);
- refine: where the gate's refinement searched (``--refine``: the host's NumPy search, or the
  Warp search of kernels/refine.py on ``--device``; rows side by side in one process);
- graph: whether MPPI's iteration replayed as one CUDA graph (``--mppi-graph``, MPPIConfig.graph;
  ``auto``, the default, is the device's default: on for CUDA, off on the CPU); the
  sample/rollout/cost/update split is timed outside it, part by part;
- spec: whether the next step's MPPI ran beside the gate (``--speculate``, RunConfig.speculate,
  ``auto`` likewise; its optimize time is then the adoption of the plan; adopted: steps whose plan
  was adopted);
- gate: predict + certify of the chosen command, including re-optimisations after rejections;
- step: the whole control step (optimize + gate + simulate) and replan Hz = 1000 / step;
- holds, uncert, exits: the timed run's hold steps, uncertified commands (0 with the gate on) and
  tube exits (planner/loop/select.py);
- audit: the collision frequency of the timed run's path over ``--audit-draws`` obstacle draws
  (the closed loop's audit, after the timed steps; '-' with ``--audit-draws 0``).
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import statistics

from planner.commands import positive_int
from planner.errors import InputError, exit_with_user_errors
from planner.timing import timed_call

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _iteration_parts(mppi, repeat: int, device: str) -> dict[str, list[float]]:
    """One MPPI iteration split into its parts [ms]: the calls ``MPPI.iterate`` makes, on the
    loop's own sampler, rollout, cost and update from its current state, each timed with the device
    synchronised around it (``timed_call``); ``repeat`` iterations. Nothing of the MPPI is replaced."""
    import torch

    parts = {k: [] for k in ("sample", "rollout", "cost", "update")}
    for _ in range(repeat):
        controls, ms = timed_call(lambda: mppi.sampler.sample(mppi.mean, mppi.std), device)
        parts["sample"].append(ms)
        if mppi.velocity_limit is not None:
            torch.clamp(controls, -mppi.velocity_limit, mppi.velocity_limit, out=controls)
        states, ms = timed_call(lambda c=controls: mppi.rollout(mppi.state, c), device)
        parts["rollout"].append(ms)
        costs, ms = timed_call(lambda s=states, c=controls: mppi.cost(s, c), device)
        parts["cost"].append(ms)
        parts["update"].append(timed_call(lambda c=controls, k=costs: mppi.update(c, k), device)[1])
    return parts


def _audit(outcome: dict) -> str:
    """The audit's collision frequency of a row's path, '-' without one (``--audit-draws 0``)."""
    audit = outcome.get("audit") or {}
    return f"{audit['collision_frequency']:6.3f}" if audit.get("draws") else f"{'-':>6}"


def _items(option: str, text: str, allowed: tuple[str, ...] | None) -> list[str]:
    """A comma-separated option's items; an InputError naming the option if one is not ``allowed``."""
    items = [item.strip() for item in str(text).split(",")]
    if not items or any(not item or (allowed is not None and item not in allowed) for item in items):
        expected = "a comma-separated list" if allowed is None else " or ".join(allowed) + ", comma-separated"
        raise InputError(f"{option} {text!r}: expected {expected}")
    return items


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--samples", default="200,500,1000")
    parser.add_argument("--horizon", type=positive_int, default=15)
    parser.add_argument("--steps", type=positive_int, default=10)
    parser.add_argument("--dynamics", default="integrator")
    parser.add_argument("--no-risk-cost", action="store_true", help="drop MPPI's collision term entirely")
    parser.add_argument(
        "--collision",
        default="auto",
        help="MPPI's collision term: auto | risk | contact | both (default auto)",
    )
    parser.add_argument(
        "--contact-shapes", default=None, help="ellipsoids | links (CollisionConfig.contact_shapes)"
    )
    parser.add_argument("--contact-resolution", type=int, default=None, help="cells of the contact meshes")
    parser.add_argument(
        "--risk-field",
        default="grid",
        choices=("grid", "exact"),
        help="risk cost's field (CollisionConfig.risk_field)",
    )
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads (default 1 on the CPU, as riskmppi plan)"
    )
    parser.add_argument(
        "--contact-pairs", type=int, default=None, help="triangle pairs per state (contact term)"
    )
    parser.add_argument(
        "--mppi-graph",
        default="auto",
        help="MPPI's iteration as a CUDA graph: auto (the device's default: on "
        "for CUDA) | off | on, comma-separated for rows side by side (MPPIConfig.graph)",
    )
    parser.add_argument(
        "--speculate",
        default="auto",
        help="the next step's MPPI beside the gate: auto (the device's default: "
        "on for CUDA) | off | on, comma-separated for rows side by side (RunConfig.speculate, "
        "planner/loop/speculate.py)",
    )
    parser.add_argument(
        "--refine",
        default="host,device",
        help="where the gate's refinement searches: host | device, "
        "comma-separated for rows side by side (GateConfig.refine_on_device)",
    )
    parser.add_argument(
        "--audit-draws",
        type=int,
        default=200,
        help="obstacle draws of the collision-frequency audit of each "
        "row's timed path (RunConfig.audit_draws; 0: none), after the timed steps",
    )
    args = parser.parse_args()
    if args.audit_draws < 0:
        raise InputError(f"--audit-draws {args.audit_draws}: expected 0 or more")
    # every row's settings checked before anything is built or printed
    try:
        counts = [positive_int(v) for v in _items("--samples", args.samples, None)]
    except argparse.ArgumentTypeError as error:
        raise InputError(f"--samples {args.samples!r}: {error}") from None
    places = _items("--refine", args.refine, ("host", "device"))
    graphs = _items("--mppi-graph", args.mppi_graph, ("auto", "off", "on"))
    speculate = _items("--speculate", args.speculate, ("auto", "off", "on"))
    rows = [(n, p, g, a) for n in counts for p in places for g in graphs for a in speculate]

    import numpy as np
    import torch

    import scenes
    from planner.device import resolve_device
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, CollisionConfig, DynamicsConfig, GateConfig, RunConfig
    from planner.mpc.mppi import MPPIConfig

    device = resolve_device(args.device)
    on_cuda = "on" if device.startswith("cuda") else "off"  # what "auto" resolves to (the configs' defaults)
    rows = [(n, p, on_cuda if g == "auto" else g, on_cuda if a == "auto" else a) for n, p, g, a in rows]
    threads = args.threads if args.threads is not None else (1 if device == "cpu" else None)
    if threads is not None:
        torch.set_num_threads(threads)
    collision = "none" if args.no_risk_cost else CollisionConfig(term=args.collision).resolved(device)
    scene = scenes.load(args.scene)
    name = torch.cuda.get_device_name(0) if device.startswith("cuda") else f"{platform.processor() or 'cpu'}"
    print(
        f"scene {pathlib.Path(args.scene).name}, dynamics {args.dynamics}, H = {args.horizon}, device {device} ({name}), "
        f"collision cost {collision} (contact shapes {args.contact_shapes or CollisionConfig.contact_shapes}, "
        f"{args.contact_resolution or 'default'} cells, {args.contact_pairs or 'default'} pairs/state), "
        f"risk field {args.risk_field}, torch threads {torch.get_num_threads()}"
        + (f" (--collision {args.collision})" if args.collision == "auto" else "")
    )
    header = (
        f"{'N':>6} {'refine':>7} {'graph':>6} {'spec':>5} {'sample':>8} {'rollout':>8} {'cost':>8} {'update':>8} {'gate':>8} {'step':>8} {'Hz':>7}"
        f" {'holds':>6} {'uncert':>6} {'exits':>6} {'adopted':>7} {'audit':>6}"
    )
    print(
        header
        + "   [ms, median; holds, uncertified commands, tube exits, collision frequency over the timed steps]"
    )
    for count, place, graph, ahead in rows:
        contact = {name: value for name, value in (("contact_shapes", args.contact_shapes),
                   ("contact_mesh_resolution", args.contact_resolution),
                   ("contact_triangle_pairs", args.contact_pairs)) if value is not None}  # fmt: skip
        cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=count, horizon=args.horizon, graph=graph == "on"),
                               dynamics=DynamicsConfig(backend=args.dynamics),
                               collision=CollisionConfig(term=args.collision, enabled=not args.no_risk_cost,
                                                         risk_field=args.risk_field, **contact),
                               gate=GateConfig(refine_on_device=place == "device"),
                               run=RunConfig(max_steps=args.steps + 2, audit_draws=args.audit_draws,
                                             speculate=ahead == "on"))  # fmt: skip
        loop = ClosedLoop(scene, cfg, device=device)
        loop.run(max_steps=2)  # warm-up: compile kernels
        result = loop.run(max_steps=args.steps)  # (its audit runs after the timed steps)
        parts = _iteration_parts(loop.mppi, args.steps, device)  # from the state the run ended in
        stage = result.arrays["stage_ms"]  # (T, 4): optimize, predict, certify, simulate
        med = {k: statistics.median(v) for k, v in parts.items() if v}
        gate = float(np.median(stage[:, 1] + stage[:, 2]))
        step = float(np.median(stage.sum(axis=1)))
        print(f"{count:>6} {place:>7} {graph:>6} {ahead:>5} {med['sample']:8.2f} {med['rollout']:8.2f} {med['cost']:8.2f} {med['update']:8.2f} "
              f"{gate:8.2f} {step:8.2f} {1000.0 / step:7.1f} {result.outcome['holds']:>6} "
              f"{result.outcome['uncertified_commands']:>6} {result.outcome['tube_exits']:>6} "
              f"{result.outcome['speculated_steps']:>7} {_audit(result.outcome)}")  # fmt: skip


if __name__ == "__main__":
    exit_with_user_errors(main)
