"""``riskmppi train DATA --model NAME --out WEIGHTS``: fit a learned dynamics model (rmdesko/train.py)."""

from __future__ import annotations

from planner.commands import seed as seed_type

HELP = "train a learned dynamics model (rmdesko, rmdesko-n, rmdesko-a, dku, lstm, mlp, transformer)"


def add_arguments(parser) -> None:
    from rmdesko.train import TrainConfig

    d = TrainConfig()
    parser.add_argument("data", help="dataset file from `riskmppi collect` (.npz)")
    parser.add_argument("--model", required=True, help="model name")
    parser.add_argument("--out", required=True, help="weights file to write (.pt)")
    parser.add_argument("--epochs", type=int, default=d.epochs)
    parser.add_argument("--batch-size", type=int, default=d.batch_size)
    parser.add_argument("--lr", type=float, default=d.learning_rate, help="network learning rate")
    parser.add_argument(
        "--multiplier-lr",
        type=float,
        default=d.multiplier_learning_rate,
        help="learning rate of the entropy Lagrange multiplier",
    )
    parser.add_argument("--validation-fraction", type=float, default=d.validation_fraction)
    parser.add_argument("--entropy-target", type=float, default=None, help="default: -dim(psi)")
    parser.add_argument("--latent-dim", type=int, default=None, help="override the paper's lifted dimension")
    parser.add_argument(
        "--lift-state",
        action="store_true",
        help="RM-DeSKO family: lift psi = [x, lambda(x)] (the paper's lift is lambda(x) alone)",
    )
    parser.add_argument(
        "--linear-prior",
        action="store_true",
        help="rmdesko: lift the state, add a constant observable and start the linear map at the "
        "least-squares one-step fit of the data (implies --lift-state)",
    )
    parser.add_argument("--hidden", default=None, help="override hidden widths, e.g. 64,128,64")
    parser.add_argument(
        "--position-weight",
        type=float,
        default=d.position_weight,
        help="loss weight of the joint positions relative to the velocities (1: plain MSE)",
    )
    parser.add_argument("--seed", type=seed_type, default=d.seed)
    parser.add_argument("--max-seconds", type=float, default=None, help="stop after this wall time")
    parser.add_argument("--log-every", type=int, default=d.log_every, help="epochs between progress lines")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")


def run(args) -> int:
    import math

    import torch

    from planner.device import resolve_device
    from planner.errors import InputError
    from rmdesko.dataset import load_dataset
    from rmdesko.errors import DatasetError
    from rmdesko.models import MODELS
    from rmdesko.train import TrainConfig, train

    if args.model.strip().lower() not in MODELS:
        raise InputError(f"--model {args.model!r}: expected one of {', '.join(MODELS)}")
    hidden = None
    if args.hidden:
        try:
            hidden = tuple(int(h) for h in args.hidden.split(","))
        except ValueError:
            raise InputError(f"--hidden {args.hidden!r}: expected comma-separated integers") from None
        if any(h < 1 for h in hidden):
            raise InputError(f"--hidden {args.hidden!r}: widths must be positive")
    for name in ("epochs", "batch_size", "log_every", "latent_dim", "threads"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')}: expected >= 1")
    # nan compares false either way: a nan learning rate used to train nothing and save the initial model
    if not (math.isfinite(args.lr) and args.lr > 0):
        raise InputError(f"--lr {args.lr}: expected a positive learning rate")
    if not (math.isfinite(args.multiplier_lr) and args.multiplier_lr >= 0):
        raise InputError(f"--multiplier-lr {args.multiplier_lr}: expected a learning rate >= 0")
    if args.max_seconds is not None and not args.max_seconds > 0:
        raise InputError(f"--max-seconds {args.max_seconds}: expected a positive time [s]")
    if args.entropy_target is not None and not math.isfinite(args.entropy_target):
        raise InputError(f"--entropy-target {args.entropy_target}: expected a finite number")
    if not args.position_weight > 0:
        raise InputError("--position-weight: expected a positive weight")
    if not 0 < args.validation_fraction < 1:
        raise InputError("--validation-fraction: expected a value in (0, 1)")
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        data = load_dataset(args.data)
    except DatasetError as exc:
        raise InputError(str(exc)) from None
    config = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        learning_rate=args.lr,
        multiplier_learning_rate=args.multiplier_lr,
        validation_fraction=args.validation_fraction,
        seed=args.seed,
        entropy_target=args.entropy_target,
        position_weight=args.position_weight,
        linear_prior=args.linear_prior,
        max_seconds=args.max_seconds,
        log_every=args.log_every,
        device=resolve_device(args.device),
    )
    print(f"training {args.model} on {data.trajectory_count} rollouts (H = {data.horizon}, nq = {data.nq})")
    overrides = {"hidden": hidden, "latent_dim": args.latent_dim}
    if args.lift_state:
        if not args.model.strip().lower().startswith("rmdesko"):
            raise InputError("--lift-state: only for the rmdesko models")
        overrides["lift_state"] = True
    if args.linear_prior and args.model.strip().lower() != "rmdesko":
        raise InputError(f"--linear-prior: only for --model rmdesko, not {args.model!r}")
    unknowns = 3 * data.nq + 1  # per state entry: A's row (2 nq), B's row (nq) and b
    if args.linear_prior and data.trajectory_count * data.horizon < unknowns:
        raise InputError(
            f"--linear-prior: {args.data} has {data.trajectory_count * data.horizon} transitions, too few to "
            f"fit the {unknowns} coefficients per state entry of the linear prior (collect more rollouts)"
        )
    train(data, args.model, config, out=args.out, **overrides)
    return 0
