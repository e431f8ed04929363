"""``riskmppi evaluate DATA WEIGHTS...``: prediction errors per model (paper Table I, Fig. 4).

Prints a Markdown table of log10 max and mean errors (mean +- std over ``--runs`` disjoint parts
of DATA), with the nominal integrator as a reference column; ``--png`` writes the per-step curves;
``--json`` prints one object ``{"models": [{"name", "max_mean", "max_std", "mean_mean",
"mean_std", "max_curve", "mean_curve"}], "runs": R, "rollouts": M, "entries": E}`` instead of the table.
"""

from __future__ import annotations

from planner.commands import seed as seed_type

HELP = "prediction error of trained dynamics models on held-out rollouts (Table I, Fig. 4)"


def add_arguments(parser) -> None:
    parser.add_argument("data", help="held-out dataset (.npz) from `riskmppi collect` (use another --seed)")
    parser.add_argument("weights", nargs="+", help="weights files from `riskmppi train`")
    parser.add_argument("--runs", type=int, default=4, help="disjoint parts of DATA (paper: 4)")
    parser.add_argument("--png", default=None, help="write the per-step error curves here")
    parser.add_argument(
        "--no-integrator", action="store_true", help="leave out the nominal integrator column"
    )
    parser.add_argument(
        "--entries",
        choices=["all", "q", "qd"],
        default="all",
        help="state entries scored: all (Table I), joint positions q, or velocities qd",
    )
    parser.add_argument("--seed", type=seed_type, default=0)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")


def run(args) -> int:
    import json
    import pathlib

    from planner.device import resolve_device
    from planner.dynamics.learned import warn_foreign_weights
    from planner.errors import InputError
    from rmdesko.checkpoint import load_weights
    from rmdesko.dataset import load_dataset
    from rmdesko.errors import DatasetError, WeightsError
    from rmdesko.evaluate import evaluate, format_table, integrator_prediction, plot_curves

    device = resolve_device(args.device)
    try:
        data = load_dataset(args.data)
        predictors = {}
        if not args.no_integrator:
            dt = float(data.metadata["dt"])
            predictors["integrator"] = lambda x0, u: integrator_prediction(x0, u, dt)
        for path in args.weights:
            model, info = load_weights(path, nq=data.nq, device=device)
            warn_foreign_weights(path, info, data.metadata.get("robot") or None, whose="the data's")
            trained_dt, data_dt = float(getattr(model.config, "dt", 0.0) or 0.0), float(data.metadata.get("dt") or 0.0)
            if trained_dt and data_dt and abs(trained_dt - data_dt) > 1e-9:  # plan refuses this pairing too
                raise InputError(f"{path}: trained at dt = {trained_dt:g} s, {args.data} was collected at "
                                 f"dt = {data_dt:g} s: its predictions would be of other steps")  # fmt: skip
            name = info["config"]["name"] + ("+state" if info["config"].get("lift_state") else "")
            label = name if name not in predictors else f"{name} ({pathlib.Path(path).stem})"
            predictors[label] = model.predict
    except (DatasetError, WeightsError) as exc:
        raise InputError(str(exc)) from None
    if not 1 <= args.runs <= data.trajectory_count:
        raise InputError(f"--runs {args.runs}: expected 1..{data.trajectory_count}")
    scores = evaluate(predictors, data, runs=args.runs, seed=args.seed, device=device, entries=args.entries)
    if args.png:
        plot_curves(
            scores, args.png, title=f"{data.metadata.get('robot', '')}, {data.trajectory_count} rollouts"
        )
    if args.json:
        models = [
            {
                "name": s.name,
                **s.summary(),
                "max_curve": s.max_curve.mean(0).tolist(),
                "mean_curve": s.mean_curve.mean(0).tolist(),
            }
            for s in scores
        ]
        print(
            json.dumps(
                {
                    "models": models,
                    "runs": args.runs,
                    "rollouts": data.trajectory_count,
                    "entries": args.entries,
                }
            )
        )
    else:
        print(format_table(scores))
        if args.png:
            print(f"wrote {args.png}")
    return 0
