"""Rollout time of every dynamics backend for N control sequences over H steps (default 1000 x 15).

    python benchmarks/rollout.py [--device cpu|cuda] [--samples 1000] [--horizon 15] [--repeat 20]
                                 [--threads T] [--weights-dir rmdesko/weights]

One row per backend: the integrator, Newton (``--newton``: the rollout's default, 4 substeps with
the mass matrix formed once per control step, launched directly, on CUDA replayed as one captured
graph, and with Warp's tile API (``tile_gemm``); then 10 substeps, and exact Featherstone at 10
substeps, its mass matrix formed every substep; planner/dynamics/newton.py) and each shipped learned model (``panda_<model>.pt``), timed
through the planner's Rollout interface (mean prediction plus, for RM-DeSKO models, the spread),
median and min of ``repeat`` calls after 3 warm-up calls, with CUDA synchronised around each.
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import statistics

from planner.errors import exit_with_user_errors
from planner.timing import call_times_ms

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--weights-dir", default=str(ROOT / "rmdesko" / "weights"))
    parser.add_argument(
        "--newton",
        action="store_true",
        help="also time the Newton rollout (default, graph, tile gemm, 10 substeps, exact)",
    )
    args = parser.parse_args()

    import torch

    from planner.device import resolve_device
    from planner.dynamics.learned import LEARNED_MODELS, LearnedRollout
    from planner.dynamics.rollout import IntegratorRollout
    from rmdesko.checkpoint import load_weights

    device = resolve_device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    n, h, nq = args.samples, args.horizon, 7
    gen = torch.Generator().manual_seed(0)
    controls = (0.4 * torch.randn(n, h, nq, generator=gen)).to(device)
    state = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785] + [0.0] * nq, device=device)

    backends = {"integrator": IntegratorRollout(nq, 0.02, sample_count=n, horizon=h, device=device)}
    if args.newton:
        from planner.dynamics.newton import NewtonRollout
        from scenes.robots import load_robot

        panda = load_robot("panda")
        options = dict(sample_count=n, horizon=h, device=device)
        # the default first (4 substeps, the mass matrix once per step), exact Featherstone at 10 last
        backends["newton (direct)"] = NewtonRollout(panda, 0.02, graph=False, **options)
        if device.startswith("cuda"):
            backends["newton (graph)"] = NewtonRollout(panda, 0.02, **options)
        backends["newton (tile gemm, direct)"] = NewtonRollout(
            panda, 0.02, graph=False, tile_gemm=True, **options
        )
        backends["newton (10 substeps, direct)"] = NewtonRollout(
            panda, 0.02, graph=False, substeps=10, **options
        )
        backends["newton (exact, 10 substeps, direct)"] = NewtonRollout(
            panda, 0.02, graph=False, substeps=10, mass_matrix_interval=1, **options
        )
    for name in LEARNED_MODELS:
        path = pathlib.Path(args.weights_dir) / f"panda_{name}.pt"
        if path.is_file():
            model, _ = load_weights(path, model=name, nq=nq, device=device)
            backends[name] = LearnedRollout(model, model.config.dt, sample_count=n, horizon=h, device=device)

    gpu = (
        torch.cuda.get_device_name(0)
        if device.startswith("cuda")
        else platform.processor() or platform.machine()
    )
    print(
        f"# rollout N = {n}, H = {h}, nq = {nq} on {device} ({gpu}), torch threads {torch.get_num_threads()}"
    )
    print("| backend | spread | median [ms] | min [ms] |")
    print("| --- | --- | --- | --- |")
    for name, rollout in backends.items():
        times = call_times_ms(lambda r=rollout: r(state, controls), args.repeat, device, warmup=3)
        model = getattr(rollout, "model", None)
        if getattr(rollout, "spread", None) is None and not hasattr(rollout, "spread_samples"):
            spread = "none"
        elif getattr(rollout, "exact_spread", False):
            spread = "exact"
        elif rollout.spread is not None:
            spread = f"{rollout.spread_samples} samples"
        else:  # rmdesko-n/-a skip the sampled (N, H, nq) spread by default (see rollout_learned)
            spread = "skipped" if model is not None and model.stochastic else "none"
        print(f"| {name} | {spread} | {statistics.median(times):.2f} | {min(times):.2f} |")


if __name__ == "__main__":
    exit_with_user_errors(main)
