"""``riskmppi plan``: JSON output keys, run record, clean errors."""

from __future__ import annotations

import json

from planner.cli import main

KEYS = {
    "success",
    "time_to_goal_s",
    "path_length_m",
    "steps",
    "certification_failures",
    "fallbacks",
    "replan_hz",
}


def test_plan_json_and_record(scenes_dir, tmp_path, capsys):
    out = tmp_path / "RUN"
    rc = main(
        [
            "plan",
            str(scenes_dir / "sphere_radius.usda"),
            "--samples",
            "64",
            "--no-gate",
            "--steps",
            "60",
            "--json",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert KEYS <= set(doc) and doc["success"] is True and doc["samples"] == 64
    assert (tmp_path / "RUN.npz").is_file() and (tmp_path / "RUN.json").is_file()


def test_plan_bad_arguments_give_one_line_errors(scenes_dir, capsys):
    scene = str(scenes_dir / "sphere_radius.usda")
    for argv, needle in (
        (["--risk", "1.5"], "--risk"),
        (["--dynamics", "magic"], "--dynamics"),
        (["--motion-noise", "gauss(1)"], "motion noise"),
        (["--device", "tpu"], "--device"),
    ):
        assert main(["plan", scene, *argv]) == 2
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err
    assert main(["plan", "/nonexistent.usda"]) == 2
