"""Link ellipsoids: minimum-volume enclosing ellipsoids of the links, posed and inflated.

An ellipsoid is E = { c + L u : |u| <= 1 }: centre c (3,) [m], axes L (3, 3) [m]
(shape matrix A = (L L^T)^-1, E = { x : (x - c)^T A (x - c) <= 1 }).

1. Nominal ellipsoids. For each ellipsoid link, the minimum-volume enclosing ellipsoid (Khachiyan's
   algorithm, float64) of the convex-hull vertices of its collision geometry in the link frame
   (``RobotDescription.ellipsoid_hull_vertices``: meshes as given, primitives replaced by
   circumscribing polytopes). Khachiyan stops at a tolerance, so A is finally rescaled by
   max_v (v - c)^T A (v - c): every vertex is inside, hence (E convex) the whole link.
   Computed once; the built-in robots' table is committed in ``scenes/robots/<name>_ellipsoids.json``
   and other URDFs are computed on first use and cached in ``~/.cache/riskmppi/ellipsoids/``
   (``default_cache_dir``), keyed by a SHA-256 of the URDF and mesh files' contents, the
   ellipsoid links and the locked and mimic joints. A link without collision geometry has none.

2. Posing: ``LinkEllipsoids.pose(q)`` runs the Warp FK and ellipsoid kernels for (N, H, nq).

3. Probabilistic inflation (``LinkEllipsoids.inflate``), with a guarantee. Let q have mean mu and
   covariance Sigma (nq, nq). Reach: rho_ej bounds the distance of any point of ellipsoid link e
   from joint j's axis over all configurations (for an upstream revolute joint: the sum of the
   joint-origin offsets down to the link plus the farthest hull vertex; for the link's own joint:
   the exact farthest distance from its axis; 1 for a prismatic joint; 0 downstream). Moving the
   joints from mu to q one at a time, a point moves at most sum_j rho_ej |q_j - mu_j| (a chord is
   shorter than its arc). On the event

       K = { (q - mu)^T Sigma^-1 (q - mu) <= s^2 }

   that sum is at most R_e = s * sqrt(rho_e^T |Sigma| rho_e) (Cauchy-Schwarz; |Sigma| elementwise),
   so the link at q lies in E_e(mu) + ball(R_e), which lies in the inflated ellipsoid
   (``kernels.ellipsoids``). Hence ALL links are inside their inflated ellipsoids simultaneously
   with probability >= P(K) >= 1 - Delta_ell, with
       s^2 = chi2_nq quantile(1 - Delta_ell)   if q is Gaussian (P(K) = 1 - Delta_ell exactly);
       s^2 = nq / Delta_ell                   for any distribution with that mean and covariance
                                              (Markov's inequality on the Mahalanobis distance).
   Given samples (S, nq) instead, mu and Sigma are their sample mean and covariance (the statement
   then holds for the empirical distribution; use many samples). The bound is conservative (the
   reach uses the triangle inequality); ``tests/test_link_ellipsoids.py`` measures its coverage.

4. Tighter, sampled (``LinkEllipsoids.inflate_sampled``, Gaussian q): MVEE of each link posed at
   joint samples, accepted only after zero failures on m fresh validation samples,
   m >= ln(beta / A) / ln(1 - Delta_ell): then P(some link outside) <= Delta_ell with
   confidence 1 - beta over the sampling (a PAC guarantee, not a deterministic one); falls back
   to (3) when validation fails.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import pathlib

import numpy as np
import warp as wp
from scipy.spatial import ConvexHull
from scipy.stats import chi2

from kernels.ellipsoids import pose_ellipsoids
from kernels.kinematics import BatchedKinematics
from planner.errors import InputError
from scenes.errors import SceneError
from scenes.robots import JOINT_PRISMATIC, JOINT_REVOLUTE, ROBOTS_DIR, RobotDescription
from scenes.scan import principal_extents

__all__ = [
    "LinkEllipsoids",
    "axes_from_shape",
    "contains",
    "default_cache_dir",
    "ellipsoid_table",
    "inflate_axes",
    "inflation_scale",
    "joint_reach",
    "step_inflated_table",
    "minimum_volume_ellipsoid",
    "write_builtin_table",
]

TABLE_VERSION = 1


def minimum_volume_ellipsoid(
    points: np.ndarray, tolerance: float = 1e-4, max_iterations: int = 50_000, core_size: int = 600
) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-volume ellipsoid containing (n, 3) points, float64.

    Khachiyan's algorithm with Todd-Yildirim away steps and rank-one updates, stopped when the
    weights satisfy (d + 1)(1 - tol) <= M_i <= (d + 1)(1 + tol) (an ellipsoid within a factor
    (1 + tol)^(d/2)-ish of the minimum volume). Large hulls (swept links have tens of thousands
    of hull vertices) are solved on a growing core set: solve on ``core_size`` points, add the
    points left outside, repeat. Returns centre c (3,) and shape A (3, 3) with
    (p - c)^T A (p - c) <= 1 for every point, guaranteed by a final rescaling over all points.
    """
    every = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(every) < 4 or not np.all(np.isfinite(every)):
        raise InputError(f"points: need at least 4 finite 3-D points, got {every.shape}")
    every = _thickened(every)
    try:
        # Joggled hull: fast on the cocircular points of swept cylinders; containment of every
        # point is restored by the final rescaling, so a joggled-away vertex costs nothing.
        P = every[ConvexHull(every, qhull_options="QJ").vertices]
    except Exception as exc:  # flat geometry has no 3-D hull
        raise InputError(f"points: geometry is flat or degenerate ({exc})") from None
    if len(P) > core_size:
        rng = np.random.default_rng(0)
        core = np.zeros(len(P), bool)
        core[rng.choice(len(P), core_size, replace=False)] = True
        for _ in range(20):
            centre, A = _khachiyan(P[core], tolerance, max_iterations)
            offsets = P - centre
            value = np.einsum("ij,jk,ik->i", offsets, A, offsets)
            outside = np.flatnonzero((value > 1.0 + tolerance) & ~core)
            if len(outside) == 0:
                break
            core[outside[np.argsort(value[outside])[-core_size:]]] = True
    else:
        centre, A = _khachiyan(P, tolerance, max_iterations)
    offsets = every - centre
    A = A / np.max(np.einsum("ij,jk,ik->i", offsets, A, offsets))
    return centre, 0.5 * (A + A.T)


def _thickened(points: np.ndarray, relative: float = 0.01, least: float = 1e-3) -> np.ndarray:
    """``points``, or where they are flat or on a line (a plate, a pad, a rod drawn as a polygon
    strip: no volume, so no ellipsoid of finite shape contains them exactly), the points with
    copies moved +-t along each thin principal direction, t = max(``least`` [m], ``relative`` x
    the largest half-width): their ellipsoid contains the shape and is finite."""
    _, directions, lo, hi = principal_extents(points)
    half = np.maximum(-lo, hi)
    if half[0] <= 0.0:
        raise InputError("points: all the points coincide (no extent)")
    t = max(least, relative * float(half[0]))
    for k in np.flatnonzero(half < t / 10):
        points = np.concatenate([points + t * directions[k], points - t * directions[k]])
    return points


def _khachiyan(P: np.ndarray, tolerance: float, max_iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Khachiyan / Todd-Yildirim iterations on hull points P (n, 3) -> (centre, A), not rescaled."""
    n, d = len(P), 3
    Q = np.vstack([P.T, np.ones(n)])  # lifted points (d + 1, n)
    u = np.full(n, 1.0 / n)
    for iteration in range(max_iterations):
        if iteration % 200 == 0:  # refresh against drift of the rank-one updates
            X_inv = np.linalg.inv((Q * u) @ Q.T)
            M = np.einsum("in,ij,jn->n", Q, X_inv, Q)
        j = int(np.argmax(M))
        active = np.flatnonzero(u > 0)
        k = int(active[np.argmin(M[active])])
        gain_up, gain_down = M[j] / (d + 1) - 1.0, 1.0 - M[k] / (d + 1)
        if max(gain_up, gain_down) <= tolerance:
            break
        if gain_up >= gain_down:
            i, beta = j, (M[j] - d - 1.0) / ((d + 1.0) * (M[j] - 1.0))
        else:  # away step: shrink the weight of the least useful point, at most to zero
            i = k
            beta = max((M[k] - d - 1.0) / ((d + 1.0) * (M[k] - 1.0)), -u[k] / (1.0 - u[k]))
        # X' = (1 - beta) X + beta q_i q_i^T  (Sherman-Morrison)
        w = X_inv @ Q[:, i]
        denominator = (1.0 - beta) + beta * M[i]
        X_inv = (X_inv - (beta / denominator) * np.outer(w, w)) / (1.0 - beta)
        M = (M - (beta / denominator) * (w @ Q) ** 2) / (1.0 - beta)
        u *= 1.0 - beta
        u[i] += beta
        u[u < 1e-14] = 0.0
    centre = P.T @ u
    return centre, np.linalg.inv((P.T * u) @ P - np.outer(centre, centre)) / d


def axes_from_shape(A: np.ndarray) -> np.ndarray:
    """L with L L^T = A^-1 (columns: semi-axes) for a positive definite shape matrix A."""
    eigenvalues, vectors = np.linalg.eigh(A)
    return vectors / np.sqrt(eigenvalues)


def contains(centre: np.ndarray, axes: np.ndarray, points: np.ndarray, slack: float = 1e-9) -> np.ndarray:
    """Boolean (..., n): points (..., n, 3) inside { c + L u : |u| <= 1 }; centre (..., 3), axes (..., 3, 3)."""
    u = np.linalg.solve(axes[..., None, :, :], (points - centre[..., None, :])[..., None])[..., 0]
    return np.einsum("...i,...i->...", u, u) <= 1.0 + slack


def inflate_axes(axes: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Axes (..., 3, 3) of an ellipsoid containing E + ball(radius) (float64; see kernels.ellipsoids)."""
    axes = np.asarray(axes, dtype=np.float64)
    radius = np.asarray(radius, dtype=np.float64)[..., None, None]
    Q = axes @ np.swapaxes(axes, -1, -2)
    safe_r = np.where(radius > 0, radius, 1.0)
    p = np.sqrt(np.trace(Q, axis1=-2, axis2=-1)[..., None, None] / (3.0 * safe_r**2))
    inflated = (1 + 1 / p) * Q + (1 + p) * safe_r**2 * np.eye(3)
    return np.where(radius > 0, np.linalg.cholesky(inflated), axes)


def default_cache_dir() -> pathlib.Path:
    """The user's riskmppi cache: ``$RISKMPPI_CACHE_DIR``, else ``$XDG_CACHE_HOME/riskmppi``, else
    ``~/.cache/riskmppi``."""
    if os.environ.get("RISKMPPI_CACHE_DIR"):
        return pathlib.Path(os.environ["RISKMPPI_CACHE_DIR"])
    return pathlib.Path(os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache") / "riskmppi"


def _fingerprint(robot: RobotDescription) -> str:
    digest = hashlib.sha256()
    digest.update(f"v{TABLE_VERSION}".encode())
    digest.update(robot.urdf_path.read_bytes())
    digest.update(json.dumps([list(robot.ellipsoid_links), sorted(robot.locked_joints.items())]).encode())
    if robot.mimic_joints:  # only when present, so that the committed built-in tables still match
        digest.update(json.dumps(sorted(robot.mimic_joints.items())).encode())
    if robot.collision_from_visual:  # likewise: the visual shapes stand for missing collisions
        digest.update(json.dumps(["collision_from_visual", list(robot.urdf.collision_from_visual)]).encode())
    for link in robot.kinematic_chain().link_names:
        for shape in robot.collision_shapes(link):
            if shape.mesh_path is not None:
                digest.update(shape.mesh_path.read_bytes())
    return digest.hexdigest()


def _compute_table(robot: RobotDescription) -> dict:
    table = {}
    for link in robot.ellipsoid_links:
        try:
            centre, A = minimum_volume_ellipsoid(robot.ellipsoid_hull_vertices(link))
            axes = axes_from_shape(A)
        except SceneError as exc:  # an unreadable mesh (scenes.urdf): which link it belongs to
            raise SceneError(f"link {link!r}: {exc}") from None
        except (InputError, np.linalg.LinAlgError) as exc:
            raise InputError(
                f"{robot.urdf_path}: link {link!r}: no bounding ellipsoid of its collision geometry ({exc})"
            ) from None
        if not (np.all(np.isfinite(centre)) and np.all(np.isfinite(axes))):
            raise InputError(
                f"{robot.urdf_path}: link {link!r}: its bounding ellipsoid is not finite (degenerate collision geometry?)"
            )
        table[link] = {"centre": centre.tolist(), "axes": axes.tolist()}
    return table


def _finite_table(data, links) -> bool:
    """A stored table holds every link, with finite numbers (one written by an older version from
    degenerate geometry may hold NaN: it is computed again instead)."""
    try:
        return all(
            np.all(np.isfinite(np.asarray(data[link]["centre"], dtype=float)))
            and np.all(np.isfinite(np.asarray(data[link]["axes"], dtype=float)))
            for link in links
        )
    except (KeyError, TypeError, ValueError):
        return False


def ellipsoid_table(
    robot: RobotDescription, cache_dir: str | os.PathLike | None = None, refresh: bool = False
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Nominal link ellipsoids {link: (centre (3,), axes (3, 3))} in the link frames [m].

    Read from the committed table of a built-in robot or from the user cache when its fingerprint
    matches the URDF and meshes; else computed (a few seconds) and written to the user cache.
    """
    fingerprint = _fingerprint(robot)
    cache_dir = pathlib.Path(cache_dir or default_cache_dir() / "ellipsoids")
    candidates = [ROBOTS_DIR / f"{robot.name}_ellipsoids.json", cache_dir / f"{fingerprint[:24]}.json"]
    data = None
    if not refresh:
        for path in candidates:
            if path.is_file():
                try:
                    stored = json.loads(path.read_text())
                except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                    continue  # a cache file cut short (a full disk, a killed write): computed again
                if not isinstance(stored, dict):
                    continue
                if stored.get("fingerprint") == fingerprint and _finite_table(
                    stored.get("ellipsoids"), robot.ellipsoid_links
                ):
                    data = stored["ellipsoids"]
                    break
    if data is None:
        data = _compute_table(robot)
        try:
            cache_dir.mkdir(parents=True, exist_ok=True)
            candidates[1].write_text(
                json.dumps({"fingerprint": fingerprint, "robot": robot.name, "ellipsoids": data}, indent=1)
            )
        except OSError:
            pass  # a read-only home only costs recomputation
    return {
        link: (np.array(data[link]["centre"]), np.array(data[link]["axes"])) for link in robot.ellipsoid_links
    }


def write_builtin_table(robot: RobotDescription) -> pathlib.Path:
    """(Re)write ``scenes/robots/<name>_ellipsoids.json`` for a built-in robot (maintainers)."""
    path = ROBOTS_DIR / f"{robot.name}_ellipsoids.json"
    doc = {
        "fingerprint": _fingerprint(robot),
        "robot": robot.name,
        "method": "Khachiyan MVEE of collision hull vertices in the link frame, rescaled to contain all",
        "ellipsoids": _compute_table(robot),
    }
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def joint_reach(robot: RobotDescription) -> np.ndarray:
    """(E, nq) rho: per radian (revolute) or metre (prismatic) of joint j, an upper bound on how far
    any point of ellipsoid link e moves, valid in every configuration within the limits [m/rad | 1]."""
    chain = robot.kinematic_chain()
    nq = robot.nq
    reach = np.zeros((len(robot.ellipsoid_links), nq))
    prismatic_travel = np.maximum(np.abs(robot.lower), np.abs(robot.upper))
    for e, link in enumerate(robot.ellipsoid_links):
        li = chain.link_index(link)
        s = int(chain.link_segment[li])
        T = chain.link_offset[li]
        v = robot.ellipsoid_hull_vertices(link) @ T[:3, :3].T + T[:3, 3]  # in the segment frame
        far = float(np.max(np.linalg.norm(v, axis=1)))
        # Walk up: distance budget from the segment's own origin, growing with each hop.
        # A joint that several segments follow (mimic joints, value = scale q_j + offset) moves
        # the point by the sum of their motions: reach_ej adds |scale| times each bound.
        budget, child = far, s
        while child > 0:
            j = int(chain.segment_q_index[child])
            scale = abs(float(chain.segment_scale[child]))
            if chain.segment_type[child] == JOINT_PRISMATIC:
                reach[e, j] += scale
            elif chain.segment_type[child] == JOINT_REVOLUTE:
                if child == s:
                    a = chain.segment_axis[child]
                    reach[e, j] += scale * float(np.max(np.linalg.norm(v - np.outer(v @ a, a), axis=1)))
                else:
                    reach[e, j] += scale * budget
            budget += float(np.linalg.norm(chain.segment_origin[child][:3, 3]))
            if chain.segment_type[child] == JOINT_PRISMATIC:
                budget += scale * float(prismatic_travel[j]) + abs(float(chain.segment_offset[child]))
            child = int(chain.segment_parent[child])
    return reach


def inflation_scale(delta_ell: float, nq: int, distribution: str = "gaussian") -> float:
    """s with P((q - mu)^T Sigma^-1 (q - mu) <= s^2) >= 1 - delta_ell: chi2 quantile (``gaussian``)
    or Markov's sqrt(nq / delta_ell) (``any``: every distribution with that covariance)."""
    if not (0.0 < float(delta_ell) < 1.0):
        raise InputError(f"delta_ell must lie in (0, 1), got {delta_ell!r}")
    if distribution == "gaussian":
        return float(math.sqrt(chi2.ppf(1.0 - delta_ell, nq)))
    if distribution == "any":
        return float(math.sqrt(nq / delta_ell))
    raise InputError(f"distribution must be 'gaussian' or 'any', got {distribution!r}")


def step_inflated_table(
    robot: RobotDescription,
    joint_std: np.ndarray,
    delta_ell: float,
    distribution: str = "gaussian",
    margin: float = 0.0,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{link: (centre (3,), axes (3, 3))} in the link frames [m]: each nominal ellipsoid grown by
    R_e + margin, R_e = s sqrt(sum_j reach_ej^2 std_j^2) the radius ``LinkEllipsoids.inflate``
    gives for joint std ``joint_std`` (nq,) [rad] at ``delta_ell`` (s = ``inflation_scale``), i.e.
    the ellipsoids the safety gate certifies after one step, plus ``margin`` [m] of clearance."""
    std = np.broadcast_to(np.asarray(joint_std, dtype=np.float64), (robot.nq,))
    if not (np.all(np.isfinite(std)) and np.all(std >= 0)) or not (np.isfinite(margin) and margin >= 0):
        raise InputError(f"joint_std must be finite and >= 0 and margin >= 0, got {std}, {margin}")
    table, reach = ellipsoid_table(robot), joint_reach(robot)
    radius = inflation_scale(delta_ell, robot.nq, distribution) * np.sqrt((reach**2) @ (std**2))
    radius = radius + float(margin)
    return {
        link: (table[link][0], inflate_axes(table[link][1], np.array(r)))
        for link, r in zip(robot.ellipsoid_links, radius)
    }


class LinkEllipsoids:
    """The robot's link ellipsoids for a fixed batch of states on one Warp device.

    Args: robot; batch_shape (N, H); device; base (4, 4) world pose of the robot root (identity).
    Attributes (after ``pose``): centres (N, H, E) wp.vec3 and axes (N, H, E) wp.mat33 (world) [m];
    ``kinematics`` is the underlying ``BatchedKinematics`` (its link_poses are valid too).
    ``links`` (E,) names, ``local`` the nominal table, ``reach`` (E, nq).
    """

    def __init__(
        self,
        robot: RobotDescription,
        batch_shape: tuple[int, int] = (1, 1),
        device: str = "cpu",
        base: np.ndarray | None = None,
    ):
        self.robot = robot
        self.device = device
        self.chain = robot.kinematic_chain()
        self.base = np.eye(4) if base is None else np.asarray(base, dtype=np.float64)
        self.links = robot.ellipsoid_links
        self.local = ellipsoid_table(robot)
        self.reach = joint_reach(robot)
        self.kinematics = BatchedKinematics(
            self.chain, batch_shape, device, self.chain.link_index(robot.end_effector_link), self.base
        )
        N, H = self.kinematics.batch_shape
        E = len(self.links)
        # the ellipsoids' links and local frames, for ``nominal`` (twice a gate step) and the kernels
        self._link_rows = np.array([self.chain.link_index(n) for n in self.links], dtype=np.int64)
        # (E, 3) and (E, 3, 3) also for E = 0: a robot without collision geometry in a scene
        # without obstacles (scenes.robots.geometry_problem refuses it among obstacles)
        self._local_c = np.array([self.local[n][0] for n in self.links], dtype=np.float64).reshape(E, 3)
        self._local_L = np.array([self.local[n][1] for n in self.links], dtype=np.float64).reshape(E, 3, 3)
        self.ellipsoid_link = wp.array(self._link_rows.astype(np.int32), dtype=wp.int32, device=device)
        self.local_centre = wp.array(self._local_c, dtype=wp.vec3, device=device)
        self.local_axes = wp.array(self._local_L, dtype=wp.mat33, device=device)
        self.reach_wp = wp.array(self.reach, dtype=wp.float32, device=device)
        self.radius = wp.zeros((N, H, E), dtype=wp.float32, device=device)
        self.centres = wp.zeros((N, H, E), dtype=wp.vec3, device=device)
        self.axes = wp.zeros((N, H, E), dtype=wp.mat33, device=device)

    def pose(
        self, q: wp.array, joint_std: wp.array | None = None, scale: float = 0.0
    ) -> tuple[wp.array, wp.array]:
        """q (N, H, nq) float32 -> (centres (N, H, E) vec3, axes (N, H, E) mat33), world [m].

        With joint_std (N, H, nq) float32 [rad | m], each ellipsoid is inflated by
        R = scale * sqrt(sum_j reach_ej^2 std_j^2) (scale from ``inflation_scale``): the Warp
        version of ``inflate`` for a diagonal covariance. Launches kernels only.
        """
        link_poses, _, _ = self.kinematics.forward(q)
        pose_ellipsoids(
            link_poses,
            self.ellipsoid_link,
            self.local_centre,
            self.local_axes,
            self.radius,
            self.centres,
            self.axes,
            self.device,
            inflate=joint_std is not None,
            joint_std=joint_std,
            reach=self.reach_wp,
            scale=scale,
        )
        return self.centres, self.axes

    def nominal(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Float64 host version of ``pose``: q (..., nq) -> centres (..., E, 3), axes (..., E, 3, 3)."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape[-1:] != (self.robot.nq,):
            raise InputError(f"q: expected (..., {self.robot.nq}) joint values, got shape {q.shape}")
        links = self.base @ self.chain.forward_numpy(q)[..., self._link_rows, :, :]
        centres = np.einsum("...ij,...j->...i", links[..., :3, :3], self._local_c) + links[..., :3, 3]
        return centres, links[..., :3, :3] @ self._local_L

    def inflate(
        self,
        mean: np.ndarray | None = None,
        covariance: np.ndarray | None = None,
        std: np.ndarray | None = None,
        samples: np.ndarray | None = None,
        delta_ell: float = 0.01,
        distribution: str = "gaussian",
    ) -> tuple[np.ndarray, np.ndarray]:
        """Ellipsoids (centres (E, 3), axes (E, 3, 3), world, float64) that contain every link
        simultaneously with probability >= 1 - delta_ell under the joint distribution given by
        mean (nq,) with covariance (nq, nq) or std (nq,), or by samples (S, nq). See the module
        docstring for the argument; distribution ``gaussian`` or ``any``."""
        nq = self.robot.nq
        if samples is not None:
            samples = np.asarray(samples, dtype=np.float64)
            if samples.ndim != 2 or samples.shape[1] != nq or len(samples) < 2:
                raise InputError(f"samples: expected (S >= 2, {nq}) joint values, got {samples.shape}")
            mean, covariance = samples.mean(axis=0), np.cov(samples, rowvar=False).reshape(nq, nq)
        if mean is None:
            raise InputError("inflate: give mean with covariance or std, or samples")
        mean = np.asarray(mean, dtype=np.float64).reshape(-1)
        if mean.shape != (nq,):
            raise InputError(f"mean: expected ({nq},) joint values, got {mean.shape}")
        if covariance is None:
            if std is None:
                raise InputError("inflate: give covariance or std with the mean")
            std = np.asarray(std, dtype=np.float64).reshape(-1)
            if std.shape != (nq,) or np.any(std < 0):
                raise InputError(f"std: expected ({nq},) non-negative values, got {std}")
            covariance = np.diag(std**2)
        covariance = np.asarray(covariance, dtype=np.float64)
        if covariance.shape != (nq, nq) or not np.all(np.isfinite(covariance)):
            raise InputError(f"covariance: expected a finite ({nq}, {nq}) matrix, got {covariance.shape}")
        if np.min(np.linalg.eigvalsh(0.5 * (covariance + covariance.T))) < -1e-12:
            raise InputError("covariance: must be positive semi-definite")
        scale = inflation_scale(delta_ell, nq, distribution)
        radius = scale * np.sqrt(np.einsum("ej,jk,ek->e", self.reach, np.abs(covariance), self.reach))
        centres, axes = self.nominal(mean)
        return centres, inflate_axes(axes, radius)

    def inflate_sampled(
        self,
        mean: np.ndarray,
        covariance: np.ndarray | None = None,
        std: np.ndarray | None = None,
        delta_ell: float = 0.01,
        confidence: float = 1e-6,
        construction_count: int = 300,
        seed: int = 0,
    ) -> tuple[np.ndarray, np.ndarray, dict]:
        """Tighter Gaussian inflation by sampling with a validated guarantee (float64, world).

        q ~ N(mean, covariance) (or diag(std^2)). Construct: for each link, the MVEE of the link's
        hull vertices posed at ``construction_count`` samples. Validate: m fresh samples with
        m >= ln(beta / A) / ln(1 - delta_ell) (beta = ``confidence``, A = number of margins tried);
        accept the ellipsoids (axes scaled by a margin 1, 1.05, 1.1, ...) only if every link is
        inside at every validation sample. If the true probability that some link leaves its
        ellipsoid exceeded delta_ell, zero failures in m samples would have probability
        <= (1 - delta_ell)^m <= beta / A; so, with confidence 1 - beta over the sampling, the
        returned ellipsoids contain all links simultaneously with probability >= 1 - delta_ell.
        If no margin passes, falls back to ``inflate`` (Gaussian, sound without sampling).
        Returns centres (E, 3), axes (E, 3, 3) and info {method, margin, validation_count}.
        """
        nq = self.robot.nq
        mean = np.asarray(mean, dtype=np.float64).reshape(-1)
        if mean.shape != (nq,):
            raise InputError(f"mean: expected ({nq},) joint values, got {mean.shape}")
        if covariance is None:
            if std is None:
                raise InputError("inflate_sampled: give covariance or std with the mean")
            covariance = np.diag(np.asarray(std, dtype=np.float64).reshape(nq) ** 2)
        covariance = np.asarray(covariance, dtype=np.float64)
        if covariance.shape != (nq, nq):
            raise InputError(f"covariance: expected ({nq}, {nq}), got {covariance.shape}")
        if not (0.0 < float(delta_ell) < 1.0) or not (0.0 < float(confidence) < 1.0):
            raise InputError("delta_ell and confidence must lie in (0, 1)")
        rng = np.random.default_rng(seed)
        factor = np.linalg.cholesky(covariance + 1e-18 * np.eye(nq))
        draw = lambda count: mean + rng.standard_normal((count, nq)) @ factor.T  # noqa: E731
        chain = self.chain
        indices = [chain.link_index(n) for n in self.links]
        hulls = []
        for link in self.links:
            v = self.robot.ellipsoid_hull_vertices(link)
            hulls.append(v[ConvexHull(v).vertices])

        def posed(q, e):  # (S, V, 3) world points of ellipsoid link e
            T = self.base @ chain.forward_numpy(q)[:, indices[e]]
            return np.einsum("sij,vj->svi", T[:, :3, :3], hulls[e]) + T[:, None, :3, 3]

        construction = draw(int(construction_count))
        centres, axes = [], []
        for e in range(len(self.links)):
            c, A = minimum_volume_ellipsoid(
                posed(construction, e).reshape(-1, 3), tolerance=1e-3, max_iterations=5000
            )
            centres.append(c)
            axes.append(axes_from_shape(A))
        centres, axes = np.array(centres), np.array(axes)
        margins = (1.0, 1.05, 1.1, 1.2, 1.4, 1.7, 2.0)
        count = int(math.ceil(math.log(confidence / len(margins)) / math.log1p(-delta_ell)))
        for margin in margins:
            validation = draw(count)
            inside = all(
                contains(centres[e], margin * axes[e], posed(validation, e)).all()
                for e in range(len(self.links))
            )
            if inside:
                return (
                    centres,
                    margin * axes,
                    {"method": "sampled", "margin": margin, "validation_count": count},
                )
        centres, axes = self.inflate(mean=mean, covariance=covariance, delta_ell=delta_ell)
        return centres, axes, {"method": "lipschitz", "margin": None, "validation_count": count}
