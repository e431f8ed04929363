"""Run checkpoints (planner/loop/checkpoint.py): a run stopped between two steps and resumed in a
fresh loop is, on the CPU, the uninterrupted run bit for bit; bad files are refused by name."""

from __future__ import annotations

import collections

import numpy as np
import pytest
import torch
from conftest import experiment_cut_at_first_checkpoint
from test_experiments import TINY as EXPERIMENT_TINY

from planner.errors import InputError
from planner.loop.checkpoint import RunCheckpoint, RunInterrupted, decode, encode
from planner.loop.closed_loop import ClosedLoop
from planner.loop.config import ClosedLoopConfig, CollisionConfig, RunConfig
from planner.loop.select import CommandSelector
from planner.mpc.mppi import MPPIConfig

#: outcome fields that measure this machine's time, not the run
TIMED = ("wall_time_s", "replan_hz", "stage_ms", "resumed_at")


@pytest.fixture(scope="module")
def sphere_scene(scenes_dir):
    import scenes

    return scenes.load(scenes_dir / "sphere_radius.usda")


def _config(**run) -> ClosedLoopConfig:
    return ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=48, horizon=8, seed=5),
        collision=CollisionConfig(term="risk"),
        run=RunConfig(max_steps=40, audit_draws=20, **run),
    )


def _stop_at(step: int, holder: dict):
    """A progress callback that asks the run's checkpoint to stop after ``step`` (what the
    experiment's SIGTERM handler does from a signal)."""

    def progress(k: int, info: dict) -> None:
        if k == step:
            holder["checkpoint"].request_stop()

    return progress


def _same_run(a, b) -> None:
    assert a.arrays.keys() == b.arrays.keys()
    for key in a.arrays:
        if key == "stage_ms":
            assert a.arrays[key].shape == b.arrays[key].shape
            continue
        if key == "rollouts_ee":  # display only: float32 in the checkpoint
            np.testing.assert_allclose(a.arrays[key], b.arrays[key], rtol=1e-6, atol=1e-7)
            continue
        np.testing.assert_array_equal(a.arrays[key], b.arrays[key], err_msg=key)
    strip = lambda o: {k: v for k, v in o.items() if k not in TIMED}  # noqa: E731
    assert strip(a.outcome) == strip(b.outcome)


@pytest.mark.parametrize("backend", ["integrator", "newton"])
def test_a_resumed_run_is_the_uninterrupted_run(sphere_scene, tmp_path, backend):
    from planner.dynamics.simulation import SimulationConfig

    simulation = SimulationConfig(backend=backend)
    whole = ClosedLoop(sphere_scene, _config(simulation=simulation)).run()
    assert whole.outcome["steps"] > 12, whole.outcome  # the stop below falls inside the run

    key = {"run": "sphere", "seed": 5}
    holder: dict = {}
    first = ClosedLoop(sphere_scene, _config(simulation=simulation), progress=_stop_at(9, holder))
    holder["checkpoint"] = checkpoint = RunCheckpoint(tmp_path / "run.pt", key, every=4, info={"commit": "a"})
    with pytest.raises(RunInterrupted) as stop:
        first.run(checkpoint=checkpoint)
    assert stop.value.step == 10 and checkpoint.saved_step == 10 and checkpoint.writes == 3  # steps 4, 8, 10

    again = RunCheckpoint(tmp_path / "run.pt", key, every=4, info={"commit": "b"}).load()
    assert again.resumes and [s["to_step"] for s in again.segments] == [10]
    assert again.segments[0]["commit"] == "a"
    resumed = ClosedLoop(sphere_scene, _config(simulation=simulation)).run(checkpoint=again)
    _same_run(whole, resumed)
    assert resumed.outcome["resumed_at"] == [10] and whole.outcome["resumed_at"] == []
    assert resumed.outcome["wall_time_s"] > 0


def test_a_run_with_holds_resumes_where_it_held(scenes_dir, tmp_path):
    """The selector's hold state (the committed park, its certificate, the hold streak, parks,
    rejections) goes through the checkpoint: a run on the hearts that holds resumes identically
    after a stop in the middle of its holds."""
    import scenes
    from planner.loop.tasks import generate_tasks

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    task = generate_tasks(scene, 1, seed=0, through_obstacles=True, max_draws=200_000)[0]
    cfg = lambda: ClosedLoopConfig(  # noqa: E731
        mppi=MPPIConfig(sample_count=48), collision=CollisionConfig(term="risk"),
        run=RunConfig(max_steps=40, audit_draws=0),
    )  # fmt: skip
    where = {"start": task.start, "goal": task.goal_position}
    holds: list[int] = []
    whole = ClosedLoop(scene, cfg(), progress=lambda k, info: info["hold"] and holds.append(k), **where).run()
    assert holds, "the run must hold for this test to check the hold state"
    stop = holds[len(holds) // 2]
    holder: dict = {}
    first = ClosedLoop(scene, cfg(), progress=_stop_at(stop, holder), **where)
    holder["checkpoint"] = RunCheckpoint(tmp_path / "hearts.pt", {"run": "hearts"}, every=0)
    with pytest.raises(RunInterrupted):
        first.run(checkpoint=holder["checkpoint"])
    state = first.selector.state_dict()
    assert decode(state["hold"]) is not None and decode(state["hold_streak"]) >= 1
    again = RunCheckpoint(tmp_path / "hearts.pt", {"run": "hearts"}).load()
    _same_run(whole, ClosedLoop(scene, cfg(), **where).run(checkpoint=again))


def test_every_selector_attribute_is_saved_or_a_component(sphere_scene):
    """A new attribute of CommandSelector is either run state (saved) or one of its COMPONENTS;
    anything ``encode`` cannot save raises instead of being dropped."""
    loop = ClosedLoop(sphere_scene, _config())
    loop.run(max_steps=3)
    saved = set(loop.selector.state_dict())
    attributes = set(vars(loop.selector))
    assert attributes - CommandSelector.COMPONENTS <= saved
    assert CommandSelector.COMPONENTS <= attributes  # no stale names
    with pytest.raises(TypeError, match="cannot save"):
        encode({"selector": loop.selector})


def test_encode_round_trips_the_state_types():
    rng = np.random.default_rng(4)
    rng.random(3)
    generator = torch.Generator().manual_seed(9)
    torch.rand(2, generator=generator)
    value = {
        "array": np.arange(6.0).reshape(2, 3), "labels": np.array(["hold", "plan"], dtype="U4"),
        "tensor": torch.arange(3, dtype=torch.float32), "deque": collections.deque([1.0, 2.0], maxlen=3),
        "pair": (np.int64(3), None), "rng": rng, "torch_rng": generator, "nested": [{"x": 1.5}],
    }  # fmt: skip
    back = decode(encode(value))
    np.testing.assert_array_equal(back["array"], value["array"])
    assert back["labels"].dtype == np.dtype("U4") and list(back["labels"]) == ["hold", "plan"]
    assert torch.equal(back["tensor"], value["tensor"])
    assert back["deque"] == value["deque"] and back["deque"].maxlen == 3
    assert back["pair"] == (3, None) and back["nested"] == [{"x": 1.5}]
    assert back["rng"].random() == rng.random()
    assert torch.equal(torch.rand(2, generator=back["torch_rng"]), torch.rand(2, generator=generator))


def test_bad_checkpoint_files_are_refused_by_name(sphere_scene, tmp_path):
    path = tmp_path / "run.pt"
    assert not RunCheckpoint(path, {"run": 1}).load().resumes  # no file: from the start
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="run.pt: unreadable"):
        RunCheckpoint(path, {"run": 1}).load()
    torch.save({"format": 99, "key": {"run": 1}}, path)
    with pytest.raises(InputError, match="format 99"):
        RunCheckpoint(path, {"run": 1}).load()
    checkpoint = RunCheckpoint(path, {"run": 1}, every=0)
    checkpoint.request_stop()
    with pytest.raises(RunInterrupted):
        ClosedLoop(sphere_scene, _config()).run(checkpoint=checkpoint)
    with pytest.raises(InputError, match="of another run"):
        RunCheckpoint(path, {"run": 2}).load()
    assert path.exists()  # a refused file is kept, not overwritten
    with pytest.raises(InputError, match="every -1"):
        RunCheckpoint(path, {"run": 1}, every=-1)
    # a run that raised sets its checkpoint aside (its state may be spoiled): not resumed, kept
    aside = RunCheckpoint(path, {"run": 1}).set_aside()
    assert aside.name == "run.pt.raised" and aside.exists() and not path.exists()
    assert not RunCheckpoint(path, {"run": 1}).load().resumes


def test_rollouts_shown_before_and_after_a_resume_of_other_counts_line_up():
    """A checkpoint of a run that showed no rollouts, resumed by one that shows 8: the steps
    before the resume get NaN rollouts, the later ones theirs; every other array continues."""
    from planner.loop.record import RunRecorder, StepRecord
    from planner.loop.select import Decision, DecisionKind

    def step(k: int, rollouts: int) -> StepRecord:
        decision = Decision(DecisionKind.PLAN, torch.full((7,), 0.1 * k), True, None, np.zeros(7))
        return StepRecord(k, decision, np.full(7, k), np.full(7, k), np.zeros(3), 1.0 / (k + 1),
                          {"optimize": 1.0, "predict": 0.0, "certify": 0.0, "simulate": 0.0},
                          np.ones((rollouts, 4, 3)))  # fmt: skip

    before = RunRecorder(7, 0.02, 4, np.zeros(3))
    before.state(np.zeros(7), np.zeros(7), np.zeros(3), 1.0)
    for k in (1, 2):
        before.add(step(k, 0))
    after = RunRecorder(7, 0.02, 4, np.zeros(3))
    after.load_state_dict(decode(encode(before.state_dict())))
    after.add(step(3, 8))
    arrays = after.arrays()
    assert arrays["rollouts_ee"].shape == (3, 8, 4, 3)
    assert np.isnan(arrays["rollouts_ee"][:2]).all() and (arrays["rollouts_ee"][2] == 1).all()
    np.testing.assert_allclose(arrays["u"][:, 0], [0.1, 0.2, 0.3])
    assert arrays["q_true"].shape == (4, 7) and list(arrays["time"]) == [0.0, 0.02, 0.04, 0.06]
    assert after.step_count == 3


#: test_experiments.py's grid, with runs long enough to stop in
TINY = EXPERIMENT_TINY.replace("max_steps = 40", "max_steps = 60")


def test_an_experiment_cut_off_by_sigterm_goes_on_from_its_checkpoint(tmp_path, capsys):
    """``riskmppi experiment --checkpoints``: SIGTERM (a device call's limit) during a run saves
    it at the end of the step in progress (the note beside the results says before which step)
    and exits 143; the next call goes on from there, and the record equals the uninterrupted
    run's (the CPU: bit for bit), listing both parts; the checkpoint is deleted when it ends."""
    import json

    from planner.cli import main
    from planner.experiments.spec import read_attempts, read_results

    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    whole = tmp_path / "whole.jsonl"
    assert main(["experiment", str(spec), "--serial", "--threads", "1", "--results", str(whole)]) == 0
    capsys.readouterr()

    results, folder = tmp_path / "cut.jsonl", tmp_path / "checkpoints"
    status, out = experiment_cut_at_first_checkpoint(spec, results, folder)
    assert status == 143, out
    (note,) = read_attempts(results)
    (saved,) = folder.glob("*.pt")
    assert saved.stem == note["id"] and note["checkpoint_step"] >= 2 and "saved before step" in out

    again = [
        "experiment",
        str(spec),
        "--serial",
        "--threads",
        "1",
        "--results",
        str(results),
        "--checkpoints",
        str(folder),
    ]
    assert main(again) == 0
    assert "1 of them go on from a checkpoint" in capsys.readouterr().out
    assert not list(folder.glob("*.pt"))  # deleted as each run ended
    records = {r["id"]: r for r in read_results(results)}
    reference = {r["id"]: r for r in read_results(whole)}
    assert records.keys() == reference.keys()
    resumed = records[note["id"]]
    assert [(s["from_step"], s["to_step"]) for s in resumed["segments"]] == [
        (0, note["checkpoint_step"]), (note["checkpoint_step"], resumed["outcome"]["steps"])
    ]  # fmt: skip
    assert resumed["outcome"]["resumed_at"] == [note["checkpoint_step"]]
    for run_id, record in records.items():
        strip = lambda o: {k: v for k, v in o.items() if k not in TIMED}  # noqa: E731
        assert json.dumps(strip(record["outcome"]), sort_keys=True) == json.dumps(
            strip(reference[run_id]["outcome"]), sort_keys=True
        ), run_id


def test_a_checkpoint_of_another_device_resumes_with_its_generators_reseeded():
    """A GPU run's file on the CPU (or back): accelerator tensors go to the loop's device, CPU
    ones (generator states) stay on the CPU, and a generator state of another device's kind
    (CUDA: 16 bytes, CPU: 5056) is replaced by the resume seed instead of failing."""
    from planner.loop.checkpoint import restore_generator

    saved = {
        "plan": {"__tensor__": torch.ones(3), "device": "cuda:0"},
        "rng": {"__tensor__": torch.zeros(16, dtype=torch.uint8), "device": "cpu"},
    }
    back = decode(saved, device="meta")  # "meta": a device a CPU-only machine has
    assert back["plan"].device.type == "meta" and back["rng"].device.type == "cpu"
    generator = torch.Generator()
    restore_generator(generator, back["rng"], 77)
    assert torch.equal(
        torch.rand(3, generator=generator), torch.rand(3, generator=torch.Generator().manual_seed(77))
    )
    exact = torch.Generator().manual_seed(3)
    state = exact.get_state()
    restore_generator(generator, state, 77)
    assert torch.equal(torch.rand(3, generator=generator), torch.rand(3, generator=exact))


def test_bad_checkpoint_options_and_files_are_refused_before_any_run(tmp_path, capsys):
    """``riskmppi experiment --checkpoints``: an unreadable file of a pending run, or one of
    another run, stops the command before it runs anything (one line naming the file, exit 2,
    the file kept); so do a folder that cannot be made, an empty path and --checkpoint-every
    without --checkpoints. Files of no pending run are counted and left alone."""
    import scenes
    from planner.cli import main
    from planner.experiments.spec import expand_runs, load_spec, make_tasks

    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    loaded = load_spec(spec)
    grid = expand_runs(loaded, make_tasks(loaded, scenes.load(loaded.scene_path), "cpu"), "cpu")
    folder, results = tmp_path / "ck", tmp_path / "r.jsonl"
    base = ["experiment", str(spec), "--serial", "--threads", "1", "--results", str(results)]
    folder.mkdir()
    bad = folder / f"{grid[1]['id']}.pt"
    bad.write_bytes(b"garbage")
    assert main([*base, "--checkpoints", str(folder)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: unreadable (UnpicklingError: not a file of tensors and plain values); delete it" in err
    assert "weights_only" not in err and "Traceback" not in err and not results.exists() and bad.exists()
    torch.save({"format": 1, "key": {"id": "x"}, "loop": {}}, bad)
    assert main([*base, "--checkpoints", str(folder)]) == 2
    assert "is of another run (its" in capsys.readouterr().err
    bad.unlink()
    (folder / "0000000000000000.pt").write_bytes(b"of no run")
    (folder / "0000000000000001.pt.raised").write_bytes(b"set aside")
    assert main([*base, "--checkpoints", str(folder), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "1 of no pending run (finished, or of another grid); 1 set aside after their run raised" in out
    plain = tmp_path / "file"
    plain.write_text("")
    for argv, message in [
        (["--checkpoints", str(plain / "sub")], "cannot make the folder"),
        (["--checkpoints", ""], "--checkpoints: an empty path"),
        (["--checkpoint-every", "3"], "--checkpoint-every: needs --checkpoints DIR"),
    ]:
        assert main([*base, *argv]) == 2
        assert message in capsys.readouterr().err
    assert not results.exists()
