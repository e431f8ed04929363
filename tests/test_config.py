"""The per-component configs: dict round trip, one clear InputError per bad value or key, and
``riskmppi plan --config RUN.json`` rerunning a recorded run."""

from __future__ import annotations

import dataclasses
import enum
import json
import math

import numpy as np
import pytest

from planner.cli import main
from planner.config_io import config_from_dict, config_to_dict
from planner.costs.weights import CostWeights
from planner.dynamics.simulation import SimulationConfig
from planner.errors import InputError
from planner.loop.config import (
    ClosedLoopConfig,
    CollisionConfig,
    CollisionTerm,
    ContactShapes,
    DynamicsConfig,
    GateConfig,
    GatePrediction,
    RiskFieldMode,
    RiskInflation,
    RunConfig,
)
from planner.loop.select import Recovery, SelectConfig
from planner.mpc.mppi import Covariance, MPPIConfig, ShiftFill


def _non_default() -> ClosedLoopConfig:
    """A config with every component away from its defaults (modes included)."""
    return ClosedLoopConfig(
        mppi=MPPIConfig(
            sample_count=17,
            horizon=6,
            iterations=2,
            dt=0.03,
            covariance="joint_step",
            shift_fill="last",
            knot_count=5,
            seed=4,
        ),  # fmt: skip
        costs=CostWeights(alpha_p=3.0, alpha_o=0.0, rejection_radius=0.1, velocity_limit_scale=0.5),
        dynamics=DynamicsConfig(backend="rmdesko", weights="w.pt", gate_prediction="model"),
        gate=GateConfig(
            enabled=False,
            swept=False,
            delta=0.1,
            zbar=50,
            ellipsoid_share=0.3,
            certify_sos=True,
            refine_budget=250,
            hold_tolerance=2e-5,
        ),  # fmt: skip
        collision=CollisionConfig(
            term="both",
            enabled=False,
            contact_shapes="ellipsoids",
            contact_margin=0.02,
            contact_triangle_pairs=64,
            contact_mesh_resolution=12,
            risk_inflation="accumulated",
            risk_probe_points=7,
            risk_field="exact",
            risk_margin=0.8,
        ),  # fmt: skip
        select=SelectConfig(max_reoptimizations=1, alternatives=2, recovery="retreat", recover_after=5),
        run=RunConfig(
            max_steps=33,
            shown_rollouts=2,
            audit_draws=7,
            seed=9,
            simulation=SimulationConfig(
                motion_noise="uniform(-0.1, 0.1)",
                observation_noise="normal(0, 0.001)",
                backend="newton",
                clip_to_limits=False,
                seed=3,
            ),
        ),  # fmt: skip
    )


def test_defaults_are_the_flat_configs_of_the_fixture_commit():
    """The values the flat ClosedLoopConfig / MPPIConfig had (tests/data/same_seed_outcomes.json's commit)."""
    c = ClosedLoopConfig()
    assert (c.mppi.sample_count, c.mppi.horizon, c.mppi.iterations, c.mppi.dt, c.mppi.gamma) == (
        1000,
        15,
        1,
        0.02,
        0.98,
    )
    assert (c.mppi.covariance, c.mppi.shift_fill, c.mppi.knot_count) == ("joint", "zero", None)
    assert (c.costs.alpha_p, c.costs.alpha_o, c.costs.alpha_c, c.costs.alpha_limits) == (
        10.0,
        0.1,
        10.0,
        100.0,
    )
    assert (c.costs.alpha_rejection, c.costs.rejection_radius, c.costs.velocity_limit_scale) == (
        1000.0,
        0.05,
        1.0,
    )
    assert (c.dynamics.backend, c.dynamics.weights, c.dynamics.gate_prediction) == (
        "integrator",
        None,
        "declared",
    )
    g = c.gate
    assert (g.enabled, g.swept, g.delta, g.zbar, g.ellipsoid_share, g.certify_sos, g.refine_budget) == (
        True, True, None, None, 0.5, False, None)  # fmt: skip
    k = c.collision
    assert (k.term, k.enabled, k.contact_shapes, k.contact_margin, k.contact_triangle_pairs) == (
        "auto", True, "links", 0.015, None)  # fmt: skip
    assert (k.risk_inflation, k.risk_probe_points, k.risk_field, k.risk_margin) == ("step", 26, "grid", 0.5)
    s = c.select
    assert (s.max_reoptimizations, s.alternatives, s.reoptimize_iterations, s.recovery, s.recover_after) == (
        3, 4, 1, Recovery.CONFIGURATION, 3)  # fmt: skip
    assert (c.run.max_steps, c.run.shown_rollouts, c.run.audit_draws, c.run.seed) == (400, 8, 200, 0)


def test_round_trip_through_a_dict_and_json():
    config = _non_default()
    data = config_to_dict(config)
    assert data["mppi"]["covariance"] == "joint_step" and data["select"]["recovery"] == "retreat"
    assert data["run"]["simulation"]["backend"] == "newton"
    back = config_from_dict(ClosedLoopConfig, json.loads(json.dumps(data)))
    assert back == config and config_to_dict(back) == data
    assert back.mppi.covariance is Covariance.JOINT_STEP and back.mppi.shift_fill is ShiftFill.LAST
    assert back.dynamics.gate_prediction is GatePrediction.MODEL and back.select.recovery is Recovery.RETREAT
    assert (
        back.collision.term is CollisionTerm.BOTH
        and back.collision.contact_shapes is ContactShapes.ELLIPSOIDS
    )
    assert back.collision.risk_inflation is RiskInflation.ACCUMULATED
    assert back.collision.risk_field is RiskFieldMode.EXACT
    assert isinstance(back.run.simulation, SimulationConfig) and back.run.simulation.seed == 3
    # and the defaults: a partial dict fills the rest
    assert config_from_dict(ClosedLoopConfig, {}) == ClosedLoopConfig()
    partial = config_from_dict(ClosedLoopConfig, {"gate": {"delta": 0.2}, "mppi": {"dt": 1}})
    assert partial.gate.delta == 0.2 and partial.gate.swept and partial.mppi.dt == 1.0


def test_every_mode_is_a_str_enum_and_every_field_has_a_docstring():
    import ast
    import inspect

    for cls in (
        MPPIConfig,
        CostWeights,
        DynamicsConfig,
        GateConfig,
        CollisionConfig,
        RunConfig,
        ClosedLoopConfig,
    ):
        for f in dataclasses.fields(cls):
            if isinstance(f.default, enum.Enum):
                assert isinstance(f.default, enum.StrEnum), (cls.__name__, f.name)
        # each field is followed by its docstring in the class body
        source = inspect.getsource(cls)
        body = ast.parse(source).body[0].body
        for i, node in enumerate(body):
            if isinstance(node, ast.AnnAssign):
                after = body[i + 1] if i + 1 < len(body) else None
                documented = isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                assert documented, f"{cls.__name__}.{node.target.id} has no docstring"


@pytest.mark.parametrize(
    "build, needle",
    [
        (lambda: MPPIConfig(covariance="full"), "MPPIConfig.covariance = 'full': expected one of joint, joint_step"),
        (lambda: MPPIConfig(shift_fill="mean"), "MPPIConfig.shift_fill = 'mean': expected one of zero, last"),
        (lambda: DynamicsConfig(gate_prediction="guess"), "dynamics.gate_prediction = 'guess': expected one of declared, model"),
        (lambda: DynamicsConfig(backend="magic"), "dynamics.backend = 'magic': expected one of integrator, newton, rmdesko"),
        (lambda: CollisionConfig(term="mesh"), "collision.term = 'mesh': expected one of auto, risk, contact, both"),
        (lambda: CollisionConfig(contact_shapes="spheres"), "collision.contact_shapes = 'spheres': expected one of links, ellipsoids"),
        (lambda: CollisionConfig(risk_inflation="open"), "collision.risk_inflation = 'open': expected one of step, accumulated"),
        (lambda: CollisionConfig(risk_field="volume"), "collision.risk_field = 'volume': expected one of grid, exact"),
        (lambda: CollisionConfig(risk_margin=1.5), "collision.risk_margin = 1.5: expected a fraction of Delta_o in [0, 1]"),
        (lambda: CollisionConfig(risk_margin=-0.1), "collision.risk_margin = -0.1: expected a fraction of Delta_o in [0, 1]"),
        (lambda: CollisionConfig(risk_margin=float("nan")), "collision.risk_margin = nan"),
        (lambda: GateConfig(delta=1.5), "gate.delta = 1.5: expected a value in (0, 1)"),
        (lambda: GateConfig(hold_tolerance=0.0), "gate.hold_tolerance = 0.0"),
        (lambda: CostWeights(alpha_p=-1.0), "CostWeights.alpha_p = -1.0"),
        (lambda: CostWeights(velocity_limit_scale=0.0), "CostWeights.velocity_limit_scale = 0.0"),
        (lambda: RunConfig(simulation=SimulationConfig(backend="mujoco")), "run.simulation.backend = 'mujoco'"),
        (lambda: RunConfig(max_steps=0), "run.max_steps = 0"),
    ],
)  # fmt: skip
def test_a_bad_value_names_the_field_the_value_and_the_choices(build, needle):
    with pytest.raises(InputError) as error:
        build()
    assert needle in str(error.value)


@pytest.mark.parametrize(
    "data, needle",
    [
        ({"gate": {"delat": 0.1}}, "gate.delat: unknown setting of GateConfig"),
        ({"mppi": {"samples": 8}}, "mppi.samples: unknown setting of MPPIConfig"),
        ({"risk_cost": False}, "risk_cost: unknown setting of ClosedLoopConfig"),
        (
            {"run": {"simulation": {"noise": "none"}}},
            "run.simulation.noise: unknown setting of SimulationConfig",
        ),
        (
            {"collision": {"term": "mesh"}},
            "collision.term = 'mesh': expected one of auto, risk, contact, both",
        ),
        ({"select": {"recovery": "brake"}}, "select.recovery = 'brake': expected one of none, persist"),
        ({"collision": {"term": 3}}, "collision.term = 3: expected one of auto, risk, contact, both"),
        ({"mppi": {"sample_count": "many"}}, "mppi.sample_count = 'many': expected an integer"),
        ({"mppi": {"sample_count": 8.0}}, "mppi.sample_count = 8.0: expected an integer"),
        ({"gate": {"enabled": 1}}, "gate.enabled = 1: expected true/false"),
        ({"gate": {"delta": "0.1"}}, "gate.delta = '0.1': expected a number or null"),
        ({"mppi": {"dt": None}}, "mppi.dt = null: expected a number"),
        ({"gate": []}, "gate = []: expected a table of GateConfig settings"),
        ({"run": {"simulation": 5}}, "run.simulation = 5: expected a table of SimulationConfig settings"),
    ],
)
def test_from_dict_names_the_key_path_of_an_unknown_key_or_a_wrong_type(data, needle):
    with pytest.raises(InputError) as error:
        config_from_dict(ClosedLoopConfig, data)
    assert needle in str(error.value)


# -- riskmppi plan --config ----------------------------------------------------------------------
PLAN = ["--samples", "16", "--horizon", "4", "--steps", "12", "--seed", "5", "--json"]
TIMING = {"wall_time_s", "replan_hz", "stage_ms"}


def _plan(argv, capsys) -> dict:
    assert main(["plan", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def test_plan_config_reruns_a_recorded_task_run(scenes_dir, tmp_path, capsys):
    """A run of task 1 (its own start and goal) recorded with --out, rerun from RUN.json alone:
    the same scene, start, goal and seeds give the same path and outcome."""
    from planner.loop.run_file import load_run

    scene = str(scenes_dir / "sphere_radius.usda")
    first = _plan([scene, "--task", "1", "--collision", "risk", *PLAN, "--out", str(tmp_path / "a")], capsys)
    again = _plan(["--config", str(tmp_path / "a.json"), "--json", "--out", str(tmp_path / "b")], capsys)
    assert {k: v for k, v in again.items() if k not in TIMING} == {
        k: v for k, v in first.items() if k not in TIMING
    }
    (a, doc_a), (b, doc_b) = load_run(tmp_path / "a"), load_run(tmp_path / "b")
    np.testing.assert_array_equal(a["q_true"], b["q_true"])
    np.testing.assert_array_equal(a["u"], b["u"])
    assert doc_a["config"] == doc_b["config"]
    recorded = doc_a["config"]["closed_loop"]
    assert (
        recorded["mppi"]["sample_count"] == 16
        and recorded["mppi"]["seed"] == 5
        and recorded["run"]["seed"] == 5
    )
    assert recorded["collision"]["term"] == "risk" and recorded["run"]["max_steps"] == 12
    import scenes

    assert not np.allclose(
        doc_a["config"]["start"], scenes.load(scene).start
    )  # the task's start, not the scene's
    np.testing.assert_array_equal(a["q_true"][0], np.float32(doc_a["config"]["start"]))


def test_plan_flags_override_the_recorded_config(scenes_dir, tmp_path, capsys):
    scene = str(scenes_dir / "sphere_radius.usda")
    _plan([scene, *PLAN, "--no-gate", "--out", str(tmp_path / "a")], capsys)
    doc = json.loads((tmp_path / "a.json").read_text())
    assert doc["config"]["closed_loop"]["gate"]["enabled"] is False
    out = _plan(["--config", str(tmp_path / "a.json"), "--steps", "3", "--seed", "2", "--json", "--out",
                 str(tmp_path / "b")], capsys)  # fmt: skip
    assert out["steps"] == 3 and out["seed"] == 2 and out["samples"] == 16 and "UNSAFE" in out["gate"]
    rerun = json.loads((tmp_path / "b.json").read_text())["config"]["closed_loop"]
    assert rerun["run"]["max_steps"] == 3 and rerun["mppi"]["seed"] == rerun["run"]["simulation"]["seed"] == 2
    assert rerun["mppi"]["horizon"] == 4 and rerun["gate"]["enabled"] is False


def _record(tmp_path, name, closed_loop, **doc) -> str:
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({"format": "riskmppi-run/1", "scene": None, "config": {"closed_loop": closed_loop},
                                **doc}))  # fmt: skip
    return str(path)


def test_plan_config_errors_are_one_line_naming_the_file_and_key(scenes_dir, tmp_path, capsys):
    scene = str(scenes_dir / "sphere_radius.usda")
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something/2"}))
    cases = [
        (["--config", str(tmp_path / "missing.json")], "missing.json: no such run record"),
        (["--config", scene], "sphere_radius.usda: not a run record (RUN.json, written by `riskmppi plan --out RUN`)"),
        (["--config", str(tmp_path / "bad.json")], "bad.json: not JSON"),
        (["--config", str(tmp_path / "other.json")], "not a riskmppi run record (format 'something/2'"),
        ([scene, "--config", _record(tmp_path, "key", {"gate": {"delat": 0.1}})], "config.closed_loop.gate.delat: unknown"),
        ([scene, "--config", _record(tmp_path, "mode", {"collision": {"term": "mesh"}})],
         "config.closed_loop.collision.term = 'mesh': expected one of auto, risk, contact, both"),
        (["--config", _record(tmp_path, "empty", {})], "give a SCENE file"),
        ([scene, "--collision", "mesh"], "--collision: collision.term = 'mesh'"),
        ([scene, "--contact-shapes", "spheres"], "--contact-shapes: collision.contact_shapes = 'spheres'"),
        ([scene, "--gate-prediction", "guess"], "--gate-prediction: dynamics.gate_prediction = 'guess'"),
        ([scene, "--simulator", "mujoco"], "--simulator: run.simulation.backend = 'mujoco'"),
        ([scene, "--dt", "-1"], "--dt: MPPIConfig: invalid dt=-1.0"),
        ([scene, "--weights", "w.pt"], "--weights: dynamics.weights = 'w.pt': expected unset: dynamics.backend 'integrator' is not learned"),
    ]  # fmt: skip
    def problem(name: str, **config) -> str:  # a record of the scene with its own start / goal
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({"format": "riskmppi-run/1", "scene": scene,
                                    "config": {"closed_loop": {}, **config}}))  # fmt: skip
        return str(path)

    panda = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]
    cases += [
        (["--config", problem("far", start=[*panda[:6], 9.0])], "start: outside the joint limits: panda_joint7=9"),
        (["--config", problem("nan", start=[math.nan, *panda[1:]])], "start: joint angles must be finite"),
        (["--config", problem("short", start=panda[:3])], "start: the robot panda has 7 joints"),
        (["--config", problem("goal", goal=[math.nan, 0.0, 0.5])], "config.goal must be 3 finite coordinates"),
        (["--config", problem("word", start="home")], "config.start and config.goal must be lists of numbers"),
        ([scene, "--out", str(tmp_path / "bad.json" / "run")], "--out " + str(tmp_path / "bad.json" / "run")),
    ]
    for argv, needle in cases:
        assert main(["plan", *argv, "--samples", "8", "--steps", "2"]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert needle in err and "\n" not in err and "Traceback" not in err, (argv, err)


def test_a_recorded_scene_is_found_from_another_folder(tmp_path, monkeypatch):
    """A record made in one folder names its scene as given there ("scene.usda") and by its
    absolute path ("scene_file"); ``plan --config`` run elsewhere loads the same file, and an older
    record without ``scene_file`` still finds a scene beside itself."""
    from planner.commands.plan import _recorded_scene

    (tmp_path / "project").mkdir()
    (tmp_path / "project" / "runs").mkdir()
    scene = tmp_path / "project" / "scene.usda"
    scene.write_text("#usda 1.0\n")
    monkeypatch.chdir(tmp_path / "project")
    from planner.loop.run_file import save_run

    result = type("Result", (), {"arrays": {"u": np.zeros((1, 7))}, "outcome": {}, "config": {},
                                 "budget": type("Budget", (), {"to_dict": lambda self: {}})()})()  # fmt: skip
    _, json_path = save_run(tmp_path / "project" / "runs" / "a", result, scene_path="scene.usda", robot="panda")
    monkeypatch.chdir(tmp_path)  # elsewhere: "scene.usda" is not here, nor beside runs/a.json
    doc = json.loads(json_path.read_text())
    assert doc["scene"] == "scene.usda" and doc["scene_file"] == str(scene.resolve())
    assert _recorded_scene({**doc, "path": json_path}) == str(scene.resolve())
    from planner.loop.run_file import scene_candidates  # what `riskmppi view RUN` looks through too

    assert scene_candidates(doc, json_path)[0] == scene.resolve()
    old = {"scene": "scene.usda", "path": tmp_path / "project" / "a.json"}  # no scene_file: beside it
    assert _recorded_scene(old) == str(tmp_path / "project" / "scene.usda")


def test_experiment_parameters_fill_and_are_checked_by_the_configs(tmp_path):
    """A spec's grid values fill ClosedLoopConfig fields and are checked there, naming the file."""
    from planner.experiments.spec import PARAMETER_FIELDS, PARAMETERS, _check_parameters, _fill

    data = {}
    for key, value in (("samples", 24), ("horizon", 6), ("dt", 0.05), ("max_steps", 9), ("delta", 0.2),
                       ("collision", "risk"), ("cost_weights", [5, 0.3])):  # fmt: skip
        _fill(data, key, value)
    config = config_from_dict(ClosedLoopConfig, data)
    assert (config.mppi.sample_count, config.mppi.horizon, config.mppi.dt) == (24, 6, 0.05)
    assert (config.run.max_steps, config.gate.delta, config.collision.term) == (9, 0.2, CollisionTerm.RISK)
    assert (config.costs.alpha_p, config.costs.alpha_o) == (5.0, 0.3)
    assert set(PARAMETER_FIELDS) | {"motion_noise"} == set(PARAMETERS)
    for raw, needle in (
        (
            {"collision": "mesh"},
            "spec.toml: parameters.collision = 'mesh': collision.term = 'mesh': expected one of",
        ),
        ({"samples": 2}, "parameters.samples = 2: MPPIConfig: invalid sample_count=2"),
        ({"horizon": 4.5}, "parameters.horizon = 4.5: mppi.horizon = 4.5: expected an integer"),
        ({"cost_weights": [[10, -1]]}, "parameters.cost_weights = [10, -1]: CostWeights.alpha_o = -1.0"),
        ({"cost_weights": 3}, "parameters.cost_weights: 3 is not an (alpha_p, alpha_o) pair"),
    ):
        with pytest.raises(InputError) as error:
            _check_parameters("spec.toml", raw)
        assert needle in str(error.value), str(error.value)


@pytest.mark.parametrize(
    "call, message",
    [
        (
            lambda v: v.check_integer("select.alternatives", -1, 0),
            "select.alternatives = -1: expected an integer >= 0",
        ),
        (
            lambda v: v.check_integer("runs", True, 1, where="x.toml"),
            "x.toml: runs = True: expected an integer >= 1",
        ),
        (lambda v: v.check_integer("runs", 2.0, 1), "runs = 2.0: expected an integer >= 1"),
        (lambda v: v.check_real("d", float("nan"), 0, 1), "d = nan: expected a number"),
        (lambda v: v.check_real("d", 0.0, 0, 1, low_open=True), r"d = 0.0: expected a value in \(0, 1\]"),
        (lambda v: v.check_real("r", -0.1, 0, unit=" [m]"), r"r = -0.1: expected a value >= 0 \[m\]"),
        (lambda v: v.require(False, "gate.delta", "x", "a number"), "gate.delta = 'x': expected a number"),
    ],
)
def test_the_one_value_checker_names_setting_value_and_expectation(call, message):
    """planner/validate.py, shared by the ClosedLoopConfig components and the experiment specs:
    bools are not counts, NaN is not a number, open and closed bounds are told apart."""
    import numpy as np

    from planner import validate

    with pytest.raises(InputError, match=message):
        call(validate)
    assert validate.check_integer("n", np.int64(3), 1) == 3 and isinstance(
        validate.check_integer("n", 3), int
    )
    assert validate.check_real("x", 1, 0, 1) == 1.0 and validate.check_real("x", 0.0, 0, 1) == 0.0
