"""The per-component configs reproduce the flat configs' outcomes exactly, seed for seed.

tests/data/same_seed_outcomes.json was written by the code at its ``commit`` (before the configs
were split, flat ClosedLoopConfig / MPPIConfig fields in each case's ``mppi`` and ``loop``); each
case here builds the same settings with today's configs and must give the same final joint
positions, success, steps, holds, certification failures and uncertified commands. The positions
agree bit for bit on the CPU that recorded them; another CPU's vector units (AVX-512 against
AVX2) round the float reductions differently, and after 30-80 closed-loop steps the positions
then differ by up to 1.7e-6 rad (a 2-core AMD EPYC with AVX-512, 2026-12-24), so they are compared to
POSITION_ATOL; the discrete outcomes must still match exactly.
A later setting that changes the planner's behaviour by default is switched off here
(``LATER_KNOBS_OFF``), so that the comparison stays one of the same algorithm.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import pytest
import torch

from planner.costs.weights import CostWeights
from planner.loop.closed_loop import ClosedLoop
from planner.loop.config import ClosedLoopConfig, CollisionConfig, GateConfig, RunConfig
from planner.loop.select import SelectConfig
from planner.loop.tasks import generate_tasks
from planner.mpc.mppi import MPPIConfig

FIXTURE = pathlib.Path(__file__).parent / "data" / "same_seed_outcomes.json"
RECORDED = {run["name"]: run for run in json.loads(FIXTURE.read_text())["runs"]}
#: how far the final joint positions [rad] may differ from the fixture's (float rounding across
#: CPUs, at most 1.7e-6 here); a changed algorithm moves them by far more: alpha_p 1 % higher by
#: 4.7e-3-0.19 rad, the next seed by 0.07-0.25 rad, on these three cases)
POSITION_ATOL = 1e-4
#: settings added after the fixture's commit whose defaults change what a run does, set to what
#: that commit did (only those SelectConfig has)
LATER_KNOBS_OFF = {"stall_steps": 0}
#: the same for GateConfig
LATER_GATE_KNOBS_OFF = {"ball_multiplier": False}


def _select(**fields) -> SelectConfig:
    known = {f.name for f in dataclasses.fields(SelectConfig)}
    return SelectConfig(**{k: v for k, v in LATER_KNOBS_OFF.items() if k in known}, **fields)


def _config(name: str) -> ClosedLoopConfig:
    """The recorded case's flat settings, written with the per-component configs."""
    if name == "sphere_default":
        config = ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=32, horizon=8), select=_select(), run=RunConfig(max_steps=80)
        )
    elif name == "hearts_through_modes":
        config = ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=32, horizon=8, covariance="joint_step", shift_fill="last"),
            collision=CollisionConfig(risk_inflation="accumulated", risk_probe_points=7),
            select=_select(recovery="retreat"),
            run=RunConfig(max_steps=30),
        )
    else:
        config = ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=32, horizon=8),
            costs=CostWeights(velocity_limit_scale=0.5, alpha_o=0.2),
            gate=GateConfig(swept=False, ellipsoid_share=0.4),
            collision=CollisionConfig(risk_field="exact"),
            select=_select(),
            run=RunConfig(max_steps=40),
        )
    config.run.audit_draws = 20
    for key, value in LATER_GATE_KNOBS_OFF.items():
        setattr(config.gate, key, value)
    return config.seeded(RECORDED[name]["seed"])


@pytest.mark.parametrize("name", sorted(RECORDED))
def test_outcome_matches_the_flat_config_run(name, scenes_dir):
    import scenes

    recorded = RECORDED[name]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the fixture's setting (the float reductions depend on it)
    try:
        scene = scenes.load(scenes_dir / recorded["scene"])
        start = goal = None
        if recorded["task"] is not None:
            task = generate_tasks(scene, recorded["task"] + 1, seed=recorded["seed"], through_obstacles=True)
            start, goal = task[-1].start, task[-1].goal_position
        result = ClosedLoop(scene, _config(name), start=start, goal=goal).run()
    finally:
        torch.set_num_threads(threads)
    outcome = result.outcome
    final_q = [float(v) for v in result.arrays["q_true"][-1]]
    assert final_q == pytest.approx(recorded["final_q"], rel=0, abs=POSITION_ATOL)
    for key in ("success", "steps", "holds", "uncertified_commands", "certification_failures"):
        assert outcome[key] == recorded[key], key
