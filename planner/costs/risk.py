"""The risk-contour collision term: the Cantelli risk of the inflated link ellipsoids, what the
gate certifies, as a smooth MPPI cost (sampled from the risk grid or the exact polynomials)."""

from __future__ import annotations

import numpy as np
import torch
import warp as wp

from kernels.falsify import fibonacci_sphere
from kernels.risk_field import RiskField, risk_polynomials
from kernels.risk_grid import RiskGrid, UnboundedRiskError, build_risk_grid
from planner.errors import InputError
from planner.safety.link_ellipsoids import LinkEllipsoids, inflation_scale
from planner.warp_bridge import to_torch, to_warp, torch_stream

__all__ = ["RiskContourCost", "PROBE_COUNT", "RISK_MARGIN", "INFLATION", "INFLATIONS", "FIELDS"]

#: probe points per link ellipsoid (the centre and a Fibonacci sphere of 25): thin ellipsoids
#: such as the Panda hand slip between the 7 points of the centre and column ends
PROBE_COUNT = 26
#: the fraction of Delta_o from which the cost counts (``RiskContourCost``'s ``margin``)
RISK_MARGIN = 0.5
#: the gate's one-step inflation (``RiskContourCost``): "accumulated" blocks narrow passages
INFLATION = "step"
INFLATIONS = ("step", "accumulated")
FIELDS = ("grid", "exact")


class RiskContourCost:
    """A ``ContactCost`` that sees what the gate sees: the Cantelli risk of the inflated link
    ellipsoids of every predicted state against the obstacles, at the gate's Delta_o.

    For state (n, h) the ellipsoids are posed at q + (h + 1) dt E[w] and inflated for a joint std
    of ``inflation``: ``"step"`` dt std(w) at every h, the one-step noise the gate inflates by when
    the closed loop, re-observing the state every step, certifies the move into state h;
    ``"accumulated"`` sqrt(h + 1) dt std(w), the open-loop spread after h + 1 steps (equal for
    h = 0; planner/safety/gate.py). The accumulated rule grows the Panda's forearm ellipsoid past the
    ~0.23 m gap between franka_hearts' Delta_o contours by h ~ 5, so every plan through the gap
    looks like a collision and MPPI stays put, hence ``step`` is the default (``INFLATION``). The
    ellipsoids are probed at P points (``probe_count``: 7 or fewer, the centre and the ends of L's
    columns; more, the centre and a Fibonacci sphere of P - 1 surface points; default
    ``PROBE_COUNT`` = 26)::

        cost[n, h] = sum_{e, p, i} relu(risk_i(x_{e,p}) - margin * Delta_o) / Delta_o

    risk_i is obstacle i's Cantelli bound (1 inside the mean obstacle; kernels/risk_field.py).
    So the cost is 0 while every probe point is well inside the Delta_o-safe set and grows to
    ~1/Delta_o per point inside an obstacle. It is the planner's stand-in for the paper's contact
    force against the risk-contour meshes (planner/costs/contact.py, pass it as ``contact``
    instead); unlike the mesh force it also covers the inflation the gate adds.

    ``field`` picks how risk_i is evaluated: ``"grid"`` (default) samples the precomputed margin
    grid of kernels/risk_grid.py (float32, trilinear, built once per scene in float64 from the exact
    P1/P2, ``grid_cells`` cells along each obstacle box's longest side); ``"exact"`` evaluates the
    moment polynomials in float64 at every probe point (kernels/risk_field.py). The cost only steers
    MPPI; the gate certifies against the exact polynomials either way (docs/benchmarks.md compares
    the two: error near the contours, time per iteration, planning outcomes). A scene with an
    obstacle no finite grid holds (a floor plane, an endless pole) gets the exact field, and so
    does ``margin`` 0 (every nonzero risk counts; ``field_mode`` says which is used).

    ``margin`` (``CollisionConfig.risk_margin``, in [0, 1]) is the fraction of Delta_o from which
    the cost counts: below 1 it also penalises the Cantelli far field that the gate certifies.

    robot; obstacles (scenes' UncertainObstacle list); delta_o; motion (gate.MotionUncertainty);
    dt [s]; delta_ell for the inflation scale; sample_count N, horizon H; device.
    """

    name = "risk"  # the closed loop's ``collision`` label of this term

    def __init__(
        self,
        robot,
        obstacles,
        delta_o: float,
        motion,
        dt: float,
        delta_ell: float,
        *,
        sample_count: int,
        horizon: int,
        device: str = "cpu",
        margin: float = RISK_MARGIN,
        probe_count: int = PROBE_COUNT,
        inflation: str = INFLATION,
        field: str = "grid",
        grid_cells: int = 96,
    ):
        n, h, nq = int(sample_count), int(horizon), robot.nq
        if inflation not in INFLATIONS:
            raise InputError(f"inflation must be one of {', '.join(INFLATIONS)}, got {inflation!r}")
        if field not in FIELDS:
            raise InputError(f"field must be one of {', '.join(FIELDS)}, got {field!r}")
        if not (np.isfinite(margin) and 0 <= margin <= 1):
            raise InputError(f"margin must be a fraction of delta_o in [0, 1], got {margin!r}")
        if int(probe_count) < 1:
            raise InputError(f"probe_count must be >= 1, got {probe_count!r}")
        self.inflation, self.field_mode = inflation, field
        self.delta_o, self.margin, self.device = float(delta_o), float(margin), device
        self.links = LinkEllipsoids(robot, (n, h), device)
        self.scale = inflation_scale(delta_ell, nq, motion.distribution)
        steps = torch.arange(1, h + 1, dtype=torch.float32, device=device).view(1, h, 1)
        self.offset = (dt * motion.mean * steps).expand(1, h, nq).contiguous()  # (1, H, nq) [rad]
        growth = steps.sqrt() if inflation == "accumulated" else torch.ones_like(steps)
        self.joint_std = (dt * motion.std * growth).expand(n, h, nq).contiguous()  # (N, H, nq) [rad]
        self.q = torch.zeros(n, h, nq, dtype=torch.float32, device=device)
        self._q_wp, self._std_wp = (
            to_warp(self.q, wp.float32, "q"),
            to_warp(self.joint_std, wp.float32, "joint_std"),
        )
        self.centres = to_torch(self.links.centres)  # (N, H, E, 3)
        self.axes = to_torch(self.links.axes)  # (N, H, E, 3, 3)
        if probe_count <= 7:  # centre and the six ends of L's columns
            probe = torch.cat([torch.zeros(1, 3), torch.eye(3), -torch.eye(3)])
        else:  # centre and a Fibonacci sphere: c + L u is on the surface for every unit u
            sphere = torch.as_tensor(fibonacci_sphere(probe_count - 1))
            probe = torch.cat([torch.zeros(1, 3, dtype=torch.float64), sphere]).float()
        self.probe = probe.to(device)  # (P, 3) in the unit ball
        probe = self.probe
        self.obstacle_count = len(obstacles)
        model = None
        if field == "grid" and self.margin == 0:  # every nonzero risk counts: no finite box holds it
            self.field_mode = "exact"
        if self.field_mode == "grid":
            # the grid's box holds every risk above floor; below the cost's threshold nothing is lost
            floor = min(0.01, 0.5 * self.margin * self.delta_o)
            moments = [(o.mean_polynomial.to_arrays(), o.variance_polynomial.to_arrays()) for o in obstacles]
            transforms = np.array([o.world_to_local for o in obstacles]).reshape(-1, 4, 4)
            try:
                model = build_risk_grid(moments, transforms, floor=floor, cells=grid_cells,
                                        bounds=[o.bounds for o in obstacles])  # fmt: skip
            except UnboundedRiskError:  # a floor plane or an endless pole: no box holds it
                self.field_mode = "exact"
        if model is not None:
            self.grid = RiskGrid(model, device)
            self._probe_wp = to_warp(probe.float().contiguous(), wp.vec3, "probes")
            self.ellipsoid_costs = torch.zeros(
                n, h, self.centres.shape[2], dtype=torch.float32, device=device
            )
            self._ellipsoid_costs_wp = to_warp(self.ellipsoid_costs, wp.float32, "ellipsoid_costs")
            self.total = torch.zeros(n, h, dtype=torch.float32, device=device)  # (N, H), the result buffer
            return
        edge = self.centres.shape[2] * probe.shape[0]
        self.points = torch.zeros(n, h, edge, 3, dtype=torch.float64, device=device)
        self._points_wp = to_warp(self.points.view(-1, 3), wp.vec3d, "points")
        moments = [risk_polynomials(o) for o in obstacles]
        transforms = np.array([o.world_to_local for o in obstacles]).reshape(-1, 4, 4)
        self.field = RiskField(moments, transforms, n * h * edge, device)  # eps 0: a cost, not a proof
        self.risk = to_torch(self.field.risk)  # (N H E P, K)
        self.obstacle_count = len(obstacles)

    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        """Risk cost (N, H) of predicted states X (N, H, 2 nq).

        With the grid field the result is the cost's own buffer: the next call overwrites it.
        """
        nq = self.q.shape[-1]
        n, h = self.q.shape[:2]
        torch.add(states[..., :nq], self.offset, out=self.q)
        if self.field_mode == "grid":
            with torch_stream(self.device):
                self.links.pose(self._q_wp, self._std_wp, self.scale)
                self.grid.ellipsoid_cost(self.links.centres, self.links.axes, self._probe_wp,
                                         self.margin * self.delta_o, self.delta_o, self._ellipsoid_costs_wp)  # fmt: skip
            torch.sum(self.ellipsoid_costs, dim=-1, out=self.total)
            return self.total if states.dtype == torch.float32 else self.total.to(states.dtype)
        with torch_stream(self.device):
            self.links.pose(self._q_wp, self._std_wp, self.scale)
        # points = c + L u for the probe directions u: (N, H, E, P, 3)
        points = self.centres.unsqueeze(3) + torch.einsum("nheij,pj->nhepi", self.axes, self.probe)
        self.points.view(n, h, -1, 3).copy_(points.reshape(n, h, -1, 3))
        if self.obstacle_count == 0:
            return torch.zeros(n, h, dtype=states.dtype, device=states.device)
        with torch_stream(self.device):
            self.field.launch(self._points_wp, self.points.shape[0] * self.points.shape[1] * self.points.shape[2],
                              self.delta_o)  # fmt: skip
        excess = torch.relu(self.risk - self.margin * self.delta_o) / self.delta_o  # (N H E P, K)
        return excess.view(n, h, -1).sum(dim=-1).to(states.dtype)
