"""Trajectory datasets for learning the arm's noisy one-step dynamics (paper section IV-A).

A dataset holds M short rollouts of the noisy arm:

    states  X (M, H+1, 2nq)  [rad, rad/s]   x_k = (q_k, qdot_k); X[:, 0] is the sampled start
    actions U (M, H, nq)                     u_k applied between x_k and x_{k+1}
                                             (units as the simulator's control: see metadata)

File format (``.npz``, read with ``allow_pickle=False``, so a file cannot run code):

    states    float32 (M, H+1, 2nq)
    actions   float32 (M, H, nq)
    metadata  0-d unicode array holding one JSON object with at least
              format      "riskmppi-trajectories"
              version     1
              robot       robot name or URDF path (str)
              nq          joint count (int)
              dt          control period [s] (float)
              horizon     H (int)
              noise       motion noise w_d, e.g. "normal(0.2, 0.2)" (str)
              seed        random seed of the collection (int)
              control     what u means, e.g. "joint_velocity" (str)
              and any further JSON values (scene, backend, offsets, ...).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import zipfile
from typing import Any

import numpy as np

from .errors import DatasetError

__all__ = ["FORMAT", "VERSION", "REQUIRED_METADATA", "TrajectoryDataset", "load_dataset"]

FORMAT = "riskmppi-trajectories"
VERSION = 1
#: metadata keys every dataset must carry, with their JSON types
REQUIRED_METADATA: dict[str, type | tuple[type, ...]] = {
    "robot": str,
    "nq": int,
    "dt": (int, float),
    "horizon": int,
    "noise": str,
    "seed": int,
    "control": str,
}


@dataclasses.dataclass
class TrajectoryDataset:
    """States, actions and metadata of M noisy rollouts of H steps.

    Attributes:
        states: (M, H+1, 2nq) float32 [rad, rad/s].
        actions: (M, H, nq) float32.
        metadata: JSON-serialisable dict; see the module docstring for the required keys.
    """

    states: np.ndarray
    actions: np.ndarray
    metadata: dict[str, Any]

    def __post_init__(self) -> None:
        self.states = np.ascontiguousarray(self.states, dtype=np.float32)
        self.actions = np.ascontiguousarray(self.actions, dtype=np.float32)
        self.metadata = dict(self.metadata)
        self.metadata.setdefault("format", FORMAT)
        self.metadata.setdefault("version", VERSION)
        validate(self.states, self.actions, self.metadata, where="dataset")

    @property
    def trajectory_count(self) -> int:
        """M, the number of rollouts."""
        return int(self.states.shape[0])

    @property
    def horizon(self) -> int:
        """H, the number of steps of each rollout."""
        return int(self.actions.shape[1])

    @property
    def nq(self) -> int:
        """Joint count."""
        return int(self.actions.shape[2])

    def subset(self, index: np.ndarray) -> TrajectoryDataset:
        """The rollouts ``index`` (any NumPy index into the first axis), same metadata."""
        return TrajectoryDataset(self.states[index], self.actions[index], dict(self.metadata))

    def split(self, validation_fraction: float, seed: int = 0) -> tuple[TrajectoryDataset, TrajectoryDataset]:
        """Random (train, validation) split; validation gets round(M * fraction) rollouts, >= 1."""
        if not 0.0 < validation_fraction < 1.0:
            raise DatasetError(f"validation_fraction: expected a value in (0, 1), got {validation_fraction}")
        m = self.trajectory_count
        if m < 2:
            raise DatasetError(f"dataset: need at least 2 rollouts to split, got {m}")
        order = np.random.default_rng(seed).permutation(m)
        n_val = min(max(1, round(m * validation_fraction)), m - 1)
        return self.subset(np.sort(order[n_val:])), self.subset(np.sort(order[:n_val]))

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Write the ``.npz`` file (compressed); returns its path."""
        path = pathlib.Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            states=self.states,
            actions=self.actions,
            metadata=np.array(json.dumps(self.metadata, sort_keys=True)),
        )
        return path


def validate(states: np.ndarray, actions: np.ndarray, metadata: dict[str, Any], where: str) -> None:
    """Raise DatasetError naming ``where`` and the field when shapes, values or metadata are wrong."""
    if states.ndim != 3:
        raise DatasetError(f"{where}: states: expected shape (M, H+1, 2nq), got {states.shape}")
    if actions.ndim != 3:
        raise DatasetError(f"{where}: actions: expected shape (M, H, nq), got {actions.shape}")
    m, h1, nx = states.shape
    ma, h, nq = actions.shape
    if m == 0 or h == 0 or nq == 0:
        raise DatasetError(f"{where}: empty dataset (states {states.shape}, actions {actions.shape})")
    if ma != m:
        raise DatasetError(f"{where}: states hold {m} rollouts but actions hold {ma}")
    if h1 != h + 1:
        raise DatasetError(f"{where}: states have {h1} steps, expected actions' H + 1 = {h + 1}")
    if nx != 2 * nq:
        raise DatasetError(f"{where}: states have {nx} columns, expected 2 * nq = {2 * nq}")
    for name, array in (("states", states), ("actions", actions)):
        if not np.all(np.isfinite(array)):
            raise DatasetError(f"{where}: {name}: contains NaN or infinite values")
    if metadata.get("format") != FORMAT:
        raise DatasetError(f"{where}: metadata.format: expected {FORMAT!r}, got {metadata.get('format')!r}")
    if metadata.get("version") != VERSION:
        raise DatasetError(f"{where}: metadata.version: expected {VERSION}, got {metadata.get('version')!r}")
    for key, kind in REQUIRED_METADATA.items():
        if key not in metadata:
            raise DatasetError(f"{where}: metadata.{key}: missing")
        value = metadata[key]
        if isinstance(value, bool) or not isinstance(value, kind):
            raise DatasetError(f"{where}: metadata.{key}: expected {kind}, got {value!r}")
    if metadata["nq"] != nq:
        raise DatasetError(f"{where}: metadata.nq = {metadata['nq']} but actions have {nq} joints")
    if metadata["horizon"] != h:
        raise DatasetError(f"{where}: metadata.horizon = {metadata['horizon']} but actions have {h} steps")
    if not metadata["dt"] > 0:
        raise DatasetError(f"{where}: metadata.dt: expected a positive period [s], got {metadata['dt']}")


def load_dataset(path: str | os.PathLike) -> TrajectoryDataset:
    """Read and validate a dataset file written by :meth:`TrajectoryDataset.save`.

    Raises FileNotFoundError when missing and DatasetError (naming the file) when unusable.
    """
    path = pathlib.Path(path)
    if not path.exists():
        raise FileNotFoundError(2, "dataset not found", str(path))
    with open(path, "rb") as handle:
        magic = handle.read(4)
    if magic != b"PK\x03\x04":  # an .npz is a zip archive; np.load would try a pickle
        raise DatasetError(f"{path}: not an .npz dataset (expected the zip archive `riskmppi collect` writes)")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = {"states", "actions", "metadata"} - set(data.files)
            if missing:
                raise DatasetError(f"{path}: not a riskmppi dataset: missing arrays {sorted(missing)}")
            states, actions, meta_text = data["states"], data["actions"], data["metadata"]
    except DatasetError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # a truncated copy: BadZipFile
        raise DatasetError(f"{path}: not a readable .npz dataset, corrupt or cut short? ({exc})") from None
    try:
        metadata = json.loads(str(meta_text[()]))
    except (ValueError, TypeError) as exc:
        raise DatasetError(f"{path}: metadata: not valid JSON ({exc})") from exc
    if not isinstance(metadata, dict):
        raise DatasetError(f"{path}: metadata: expected a JSON object")
    if not (np.issubdtype(states.dtype, np.floating) and np.issubdtype(actions.dtype, np.floating)):
        raise DatasetError(f"{path}: states/actions: expected floating-point arrays")
    validate(states, actions, metadata, where=str(path))
    return TrajectoryDataset(states, actions, metadata)
