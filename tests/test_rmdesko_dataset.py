"""Dataset format: round trip, validation, refusal of bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rmdesko.dataset import TrajectoryDataset, load_dataset
from rmdesko.errors import DatasetError
from tests.rmdesko_systems import linear_noisy_dataset


def test_round_trip_and_split(tmp_path):
    data = linear_noisy_dataset(m=20, horizon=4, nq=2)
    path = data.save(tmp_path / "d.npz")
    back = load_dataset(path)
    assert np.array_equal(back.states, data.states) and np.array_equal(back.actions, data.actions)
    assert back.metadata == data.metadata and back.horizon == 4 and back.nq == 2
    train, val = back.split(0.25, seed=1)
    assert train.trajectory_count == 15 and val.trajectory_count == 5
    # disjoint and complete
    rows = {tuple(r) for r in np.concatenate([train.states[:, 0], val.states[:, 0]])}
    assert len(rows) == 20


def test_validation_errors():
    data = linear_noisy_dataset(m=4, horizon=3, nq=2)
    with pytest.raises(DatasetError, match="2 \\* nq"):
        TrajectoryDataset(data.states[..., :3], data.actions, data.metadata)
    with pytest.raises(DatasetError, match="H \\+ 1"):
        TrajectoryDataset(data.states[:, :3], data.actions, data.metadata)
    with pytest.raises(DatasetError, match="rollouts"):
        TrajectoryDataset(data.states[:3], data.actions, data.metadata)
    bad = data.states.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(DatasetError, match="NaN"):
        TrajectoryDataset(bad, data.actions, data.metadata)
    meta = dict(data.metadata)
    del meta["dt"]
    with pytest.raises(DatasetError, match="metadata.dt"):
        TrajectoryDataset(data.states, data.actions, meta)
    with pytest.raises(DatasetError, match="metadata.nq"):
        TrajectoryDataset(data.states, data.actions, {**data.metadata, "nq": 3})
    with pytest.raises(DatasetError, match="validation_fraction"):
        data.split(1.5)


def test_bad_files_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_dataset(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all")
    with pytest.raises(DatasetError, match="junk.npz"):
        load_dataset(junk)
    other = tmp_path / "other.npz"
    np.savez(other, states=np.zeros((2, 3, 4)))
    with pytest.raises(DatasetError, match="missing arrays"):
        load_dataset(other)
    data = linear_noisy_dataset(m=4, horizon=3, nq=2)
    wrong = tmp_path / "wrong.npz"
    np.savez(
        wrong,
        states=data.states,
        actions=data.actions,
        metadata=np.array(json.dumps({**data.metadata, "format": "something-else"})),
    )
    with pytest.raises(DatasetError, match="format"):
        load_dataset(wrong)
