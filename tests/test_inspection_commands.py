"""``riskmppi scene``, ``risk``, ``certify`` and ``plan`` as a new user meets them: an empty scene,
a goal inside an obstacle, what the scene summary shows (QA defects, issue list of helper C).

References: the NumPy ``Scene.risk`` (not the Warp field the commands use), Monte Carlo over the
obstacle parameters, and the analytic sphere of ``sphere_radius.usda``.
"""

from __future__ import annotations

import json

import numpy as np

import scenes
from planner.cli import main
from scenes.shipped import PANDA_READY


def _empty_scene(tmp_path) -> str:
    path = tmp_path / "empty.usda"
    scenes.save(scenes.Scene("panda", PANDA_READY, 0.1, [0.5, 0.2, 0.35], 0.1), path)
    return str(path)


def test_empty_scene_risk_and_certify_agree(tmp_path, capsys):
    path = _empty_scene(tmp_path)
    points = ["0.5,0,0.5", "0,0,0"]
    assert main(["risk", path, *points, "--json"]) == 0
    risk = json.loads(capsys.readouterr().out)
    assert risk["obstacles"] == [] and risk["max_risk"] == [0.0, 0.0] and risk["safe"] == [True, True]
    assert scenes.load(path).safe(np.zeros((2, 3))).all()  # the NumPy reference agrees
    argv = ["certify", path, "--ellipsoid", "0.5,0,0.5,0.1,0.1,0.1", "--ellipsoid", "0,0,0,1,1,1"]
    assert main([*argv, "--json"]) == 0
    cert = json.loads(capsys.readouterr().out)
    assert [e["certified"] for e in cert["ellipsoids"]] == [True, True]
    assert all(e["obstacles"] == [] for e in cert["ellipsoids"])
    assert main([*argv, "--swept", "0.6,0,0.5,0.1,0.1,0.1", "--swept", "1,0,0,1,1,1", "--json"]) == 0
    assert all(e["certified"] for e in json.loads(capsys.readouterr().out)["ellipsoids"])
    # the text forms say so in words
    assert main(["risk", path, *points]) == 0
    assert "no obstacles: risk 0" in capsys.readouterr().out
    assert main(argv) == 0
    assert "no obstacles: every ellipsoid is certified" in capsys.readouterr().out
