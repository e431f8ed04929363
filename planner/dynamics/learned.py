"""Learned rollout backends (``rmdesko``, ``rmdesko-n``, ``rmdesko-a``, ``dku``, ``lstm``, ``mlp``,
``transformer``) behind the ``Rollout`` protocol of planner/dynamics/rollout.py.

    X (N, H, 2nq) = model.predict(x_t repeated N times, U (N, H, nq))      mean prediction

Spread (std of q, (N, H, nq) [rad]) for the stochastic RM-DeSKO family:
- ``rmdesko`` (linear B): exact. With psi_0 ~ N(lambda, diag(sigma^2)) and the linear map
  x_k = C A^k psi_0 + (terms in u), x_k is Gaussian with covariance
  S_k = C A^k diag(sigma^2) (C A^k)^T (normalised units), the same for every sample n because
  all N rollouts start at x_t; std q_k = sqrt(diag S_k)[:nq] * state_std[:nq].
- ``rmdesko-n`` / ``rmdesko-a`` (B depends on x): ``spread_samples`` samples of psi_0 are
  propagated through the nonlinear model and their std is taken (DESIGN.md section 5). That costs
  ``spread_samples`` times the rollout (0.5-1.5 s for N = 1000, H = 15 on a 2-core CPU), and only
  ``predict``'s one-step spread feeds the safety gate, so ``__call__`` computes it only with
  ``sampled_rollout_spread=True`` (else ``spread`` stays None); ``predict`` always samples.
Deterministic models report ``spread = None``.

Weights: ``weights`` (a file from ``riskmppi train``) or the shipped file
``rmdesko/weights/<robot>_<model>.pt`` (see docs/benchmarks.md for the command that made it).
"""

from __future__ import annotations

import pathlib
import sys

import torch

from planner.errors import InputError
from rmdesko.checkpoint import load_weights
from rmdesko.errors import WeightsError
from rmdesko.koopman import RMDeSKO

__all__ = ["LEARNED_MODELS", "LearnedRollout", "make_learned_rollout", "shipped_weights"]

LEARNED_MODELS = ("rmdesko", "rmdesko-n", "rmdesko-a", "dku", "lstm", "mlp", "transformer")
WEIGHTS_DIR = pathlib.Path(__file__).resolve().parents[2] / "rmdesko" / "weights"


def shipped_weights(model: str, robot: str) -> pathlib.Path:
    """Path of the shipped weights for ``model`` on ``robot`` (``panda``, ``ur5e``); InputError if none."""
    path = WEIGHTS_DIR / f"{robot}_{model}.pt"
    if not path.is_file():
        have = ", ".join(sorted(p.stem for p in WEIGHTS_DIR.glob("*.pt"))) or "none"
        raise InputError(
            f"--dynamics {model}: no shipped weights for robot {robot!r} ({path.name}; shipped: {have}); "
            "train some with `riskmppi collect` and `riskmppi train`"
        )
    return path


class LearnedRollout:
    """A trained dynamics model as an MPPI rollout, on the planner's device, under no_grad.

    model: an rmdesko DynamicsModel (moved to ``device``, eval mode). dt: the planner's step [s];
    must equal the model's training dt when that is recorded. sample_count, horizon: N, H of the
    preallocated output buffers. spread_samples: samples for the nonlinear stochastic variants;
    sampled_rollout_spread: also sample their (N, H, nq) spread in ``__call__`` (see above).
    """

    def __init__(
        self,
        model,
        dt: float,
        *,
        sample_count: int,
        horizon: int,
        device: str = "cpu",
        spread_samples: int = 16,
        sampled_rollout_spread: bool = False,
        seed: int = 0,
    ):
        trained_dt = float(getattr(model.config, "dt", 0.0) or 0.0)
        if trained_dt and abs(trained_dt - dt) > 1e-9:
            raise InputError(
                f"learned model was trained at dt = {trained_dt} s, the planner runs at dt = {dt} s"
            )
        self.model = model.to(device).eval()
        self.dof, self.dt, self.device = model.config.nq, float(dt), torch.device(device)
        self.sample_count, self.horizon = sample_count, horizon
        self.spread_samples = spread_samples
        self.exact_spread = isinstance(model, RMDeSKO)
        self.rollout_spread = model.stochastic and (self.exact_spread or sampled_rollout_spread)
        nq = self.dof
        self.states = torch.zeros(sample_count, horizon, 2 * nq, device=self.device)
        self.spread: torch.Tensor | None = (
            torch.zeros(sample_count, horizon, nq, device=self.device) if self.rollout_spread else None
        )
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    @torch.no_grad()
    def _gaussian_q_std(self, x0: torch.Tensor, horizon: int) -> torch.Tensor:
        """Exact std of q_k, k = 1..H, for linear RM-DeSKO from one start x0 (1, 2nq): (H, nq) [rad]."""
        m = self.model
        _, sigma = m.encoder(m.normalize_state(x0))  # (1, L)
        A, C = m.A.weight, m.C.weight
        ca, rows = C, []
        for _ in range(horizon):
            ca = ca @ A  # C A^k
            rows.append(((ca * sigma) ** 2).sum(-1))  # diag(C A^k diag(sigma^2) A^kT C^T)
        var = torch.stack(rows)  # (H, 2nq) normalised
        return (var.sqrt() * m.state_std)[:, : self.dof]

    @torch.no_grad()
    def __call__(self, state: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
        """Predicted states X (N, H, 2 nq) from x_t (2 nq,) under U (N, H, nq) [rad/s]; sets ``spread``."""
        n, h = controls.shape[:2]
        x0 = state.reshape(1, -1).to(controls.dtype).expand(n, -1)
        predicted = self.model.predict(x0, controls)
        own = (n, h) == (self.sample_count, self.horizon)
        out = self.states if own else torch.empty_like(predicted)
        out.copy_(predicted)
        if self.rollout_spread:
            if self.exact_spread:
                std = self._gaussian_q_std(x0[:1], h).expand(n, h, self.dof)
            else:
                samples = self.model.sample(x0, controls, self.spread_samples, self.generator)
                std = samples[..., : self.dof].std(0)
            if own:
                self.spread.copy_(std)
            else:
                self.spread = std.contiguous()
        return out

    @torch.no_grad()
    def predict(self, state: torch.Tensor, command: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One step: x_{t+1} (2 nq,) under u (nq,) [rad/s], and its q spread (nq,) [rad] or None."""
        x0 = state.reshape(1, -1).to(command.dtype)
        u = command.reshape(1, 1, -1)
        nxt = self.model.predict(x0, u)[0, 0]
        if not self.model.stochastic:
            return nxt, None
        if self.exact_spread:
            return nxt, self._gaussian_q_std(x0, 1)[0]
        samples = self.model.sample(x0, u, self.spread_samples, self.generator)
        return nxt, samples[:, 0, 0, : self.dof].std(0)


def make_learned_rollout(
    name: str,
    *,
    dof: int,
    dt: float,
    sample_count: int,
    horizon: int,
    device: str = "cpu",
    robot=None,
    weights: str | pathlib.Path | None = None,
) -> LearnedRollout:
    """``make_rollout``'s learned branch: load ``weights`` (or the shipped file for ``robot``)."""
    key = name.strip().lower()
    if key not in LEARNED_MODELS:
        raise InputError(f"--dynamics {name!r}: expected one of {', '.join(LEARNED_MODELS)}")
    if weights is None:
        robot_name = getattr(robot, "name", robot)
        if not robot_name:
            raise InputError(
                f"--dynamics {name}: a robot (for the shipped weights) or a weights file is needed"
            )
        weights = shipped_weights(key, str(robot_name))
    try:
        model, info = load_weights(weights, model=key, nq=dof, device=device)
    except WeightsError as exc:
        raise InputError(str(exc)) from None
    warn_foreign_weights(weights, info, robot)
    return LearnedRollout(model, dt, sample_count=sample_count, horizon=horizon, device=device)


_WARNED: set[tuple[str, str]] = set()


def warn_foreign_weights(path, info: dict, robot, whose: str = "this scene's") -> None:
    """``foreign_weights_note`` on stderr, once a process for a file and robot (a grid's driver
    checks the file, then every run of it loads it again)."""
    other = foreign_weights_note(info, robot, whose)
    key = (str(path), str(getattr(robot, "name", robot)))
    if other is not None and key not in _WARNED:
        _WARNED.add(key)
        print(f"warning: {path}: {other}", file=sys.stderr, flush=True)


def foreign_weights_note(info: dict, robot, whose: str = "this scene's") -> str | None:
    """Why a weights file seems to be of another robot than ``robot`` (a RobotDescription or a
    name; ``whose``: where that comes from, for the message), or None. The file names the robot
    of its training data (``riskmppi collect``: the scene's robot, a built-in name or a URDF
    path); it matches the robot's name or, for a URDF path, the file name of the robot's URDF.
    Unknown on either side: None (only the joint count is checked then, by ``load_weights``)."""
    trained = str((info.get("config") or {}).get("robot") or "").strip()
    if not trained or robot is None:
        return None
    name = str(getattr(robot, "name", robot))
    urdf = getattr(robot, "urdf_path", None)
    names = {name, name.lower(), pathlib.Path(name).name} | (
        {pathlib.Path(urdf).name} if urdf is not None else set()
    )
    if trained in names or trained.lower() in names or pathlib.Path(trained).name in names:
        return None
    return (f"trained on robot {trained!r}, not on {whose} {name!r}: its predictions are of "
            "another arm (the gate still certifies the declared motion); collect and train for this robot")  # fmt: skip
