"""``riskmppi collect SCENE --out DATA``: noisy rollouts around a nominal trajectory (paper IV-A).

Writes an ``rmdesko.dataset`` ``.npz`` file (format in rmdesko/dataset.py) and prints progress.
"""

from __future__ import annotations

from planner.commands import seed as seed_type

HELP = "collect a training dataset of noisy rollouts around a nominal trajectory of a scene"


def add_arguments(parser) -> None:
    from planner.dynamics.collect import CollectConfig

    d = CollectConfig()
    parser.add_argument("scene", help="scene file (.usda / .usd); its obstacles are ignored")
    parser.add_argument("--out", required=True, help="dataset file to write (.npz)")
    parser.add_argument("--waypoints", type=int, default=d.waypoint_count, help="nominal waypoints l_n")
    parser.add_argument("--samples", type=int, default=d.samples_per_waypoint, help="rollouts per waypoint N")
    parser.add_argument("--horizon", type=int, default=d.horizon, help="steps per rollout H")
    parser.add_argument("--q-offset", type=float, default=d.q_offset, help="start offset half-width [rad]")
    parser.add_argument(
        "--qd-offset", type=float, default=d.qd_offset, help="velocity offset half-width [rad/s]"
    )
    parser.add_argument("--control-std", type=float, default=d.control_std, help="command std [rad/s]")
    parser.add_argument("--dt", type=float, default=d.dt, help="control period [s]")
    parser.add_argument(
        "--noise", default=None, help="motion noise w_d, e.g. 'normal(0.2, 0.2)' (default: the scene's)"
    )
    parser.add_argument("--backend", choices=["integrator", "newton"], default=d.backend, help="simulator")
    parser.add_argument(
        "--nominal", choices=["interpolate", "mppi"], default=d.nominal, help="nominal trajectory"
    )
    parser.add_argument("--seed", type=seed_type, default=d.seed)
    parser.add_argument("--device", default="cpu", help="cpu or cuda")


def run(args) -> int:
    import scenes
    from planner.device import resolve_device
    from planner.dynamics.collect import CollectConfig, collect

    config = CollectConfig(
        horizon=args.horizon,
        waypoint_count=args.waypoints,
        samples_per_waypoint=args.samples,
        q_offset=args.q_offset,
        qd_offset=args.qd_offset,
        control_std=args.control_std,
        dt=args.dt,
        motion_noise=args.noise,
        backend=args.backend,
        nominal=args.nominal,
        seed=args.seed,
    )
    device = resolve_device(args.device)
    scene = scenes.load(args.scene)
    data = collect(scene, config, device=device)
    path = data.save(args.out)
    print(f"wrote {path}: {data.trajectory_count} rollouts of {data.horizon} steps, nq = {data.nq}")
    return 0
