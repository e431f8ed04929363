"""``riskmppi experiment merge``: shard files of a split grid appended to a results file, on the
project's own recorded runs (experiments/results/ur5e.jsonl: closed-loop runs on a CPU and an H200)."""

from __future__ import annotations

import copy
import json
import pathlib

import pytest

from planner.cli import main
from planner.errors import InputError
from planner.experiments.spec import merge_results, outcome_differences, read_results, unreported_fields

ROOT = pathlib.Path(__file__).resolve().parents[1]
# one record per run id (the file holds some runs on two machines: rows of their own)
RECORDS = list(
    {r["id"]: r for r in reversed(read_results(ROOT / "experiments/results/ur5e.jsonl"))}.values()
)[::-1]


def _write(path: pathlib.Path, records: list[dict]) -> pathlib.Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def test_shards_with_overlap_merge_to_every_run_once(tmp_path):
    assert len(RECORDS) >= 40 and len({r["id"] for r in RECORDS}) == len(RECORDS)
    into = _write(tmp_path / "into.jsonl", RECORDS[:10])
    # three interleaved shards, the second also holding a rerun of 7 runs of the first (the grid
    # split again into another number of shards on a warm machine) and 4 already in ``into``
    shards = [RECORDS[i::3] for i in range(3)]
    shards[1] = shards[1] + shards[0][:7] + RECORDS[:4]
    paths = [_write(tmp_path / f"s{i}.jsonl", s) for i, s in enumerate(shards)]
    summary = merge_results(into, paths)
    merged = read_results(into)
    assert [r["id"] for r in merged[:10]] == [r["id"] for r in RECORDS[:10]]
    assert sorted(r["id"] for r in merged) == sorted(r["id"] for r in RECORDS)
    assert summary["added"] == len(RECORDS) - 10
    assert summary["duplicates"] == 10 + 7 + 4  # 10 of the shards' records were in ``into``
    assert summary["disagreements"] == [] and summary["drift"] == 0.0
    by_id = {r["id"]: r for r in RECORDS}
    assert all(r == by_id[r["id"]] for r in merged)  # records unchanged
    # merging again adds nothing
    assert merge_results(into, paths)["added"] == 0 and len(read_results(into)) == len(RECORDS)


def test_a_run_that_did_otherwise_is_flagged_and_the_first_kept(tmp_path):
    record = RECORDS[-1]
    other = copy.deepcopy(record)
    other["outcome"]["steps"] += 3
    other["outcome"]["success"] = not record["outcome"]["success"]
    other["outcome"]["wall_time_s"] *= 2  # a timing: never a disagreement
    drifted = copy.deepcopy(record)
    drifted["outcome"]["path_length_m"] *= 1 + 2e-5
    into = _write(tmp_path / "into.jsonl", [record])
    summary = merge_results(
        into, [_write(tmp_path / "a.jsonl", [other]), _write(tmp_path / "b.jsonl", [drifted])]
    )
    assert summary["added"] == 0 and summary["duplicates"] == 2
    assert summary["disagreements"] == [(record["id"], str(tmp_path / "a.jsonl"), ["steps", "success"])]
    assert summary["drift"] == pytest.approx(2e-5, rel=1e-3)
    assert read_results(into) == [record]
    assert outcome_differences(record, record) == {}
    # a record made before the loop reported a field lacks it (or holds None): not compared, named
    full = next(r for r in RECORDS if None not in (r["outcome"].get("walks"), r["outcome"].get("retreats")))
    older = copy.deepcopy(full)
    del older["outcome"]["walks"]
    older["outcome"]["retreats"] = None
    assert outcome_differences(older, full) == {}
    assert unreported_fields(older, full) == ["retreats", "walks"]
    older["outcome"]["steps"] += 1
    assert list(outcome_differences(older, full)) == ["steps"]


def test_reruns_at_another_commit_or_on_another_machine_are_kept(tmp_path):
    record = RECORDS[0]
    newer = {**copy.deepcopy(record), "commit": "0" * 40}
    elsewhere = {**copy.deepcopy(record), "device": "cuda:0", "card": "NVIDIA H100 80GB HBM3"}
    other_task = copy.deepcopy(record)  # the same id drawn for another task list: not the same run
    other_task["start"] = [x + 0.1 for x in record["start"]]
    into = _write(tmp_path / "into.jsonl", [record])
    summary = merge_results(into, [_write(tmp_path / "s.jsonl", [newer, elsewhere, other_task])])
    assert summary["added"] == 3 and summary["duplicates"] == 0
    assert read_results(into) == [record, newer, elsewhere, other_task]


def test_bad_input_names_the_file_and_leaves_the_results_as_they_were(tmp_path):
    into = _write(tmp_path / "into.jsonl", RECORDS[:3])
    before = into.read_bytes()
    good = _write(tmp_path / "good.jsonl", RECORDS[3:6])
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps(RECORDS[6]) + "\nnot a record\n")
    with pytest.raises(InputError, match="bad.jsonl:2"):
        merge_results(into, [good, bad])
    with pytest.raises(InputError, match="missing.jsonl: no such results file"):
        merge_results(into, [good, tmp_path / "missing.jsonl"])
    with pytest.raises(InputError, match="is the file merged into"):
        merge_results(into, [good, into])
    with pytest.raises(InputError, match="is not a results file"):
        merge_results(tmp_path, [good])
    assert into.read_bytes() == before
    # a record cut short by a crash (the time limit) is not a run: left out, the rest merged
    cut = tmp_path / "cut.jsonl"
    cut.write_text(json.dumps(RECORDS[6]) + "\n" + json.dumps(RECORDS[7])[:200])
    assert merge_results(into, [cut])["added"] == 1
    assert [r["id"] for r in read_results(into)] == [r["id"] for r in RECORDS[:3] + RECORDS[6:7]]


def test_command(tmp_path, capsys):
    into = _write(tmp_path / "into.jsonl", RECORDS[:2])
    shard = _write(tmp_path / "s.jsonl", RECORDS[1:5])
    assert main(["experiment", "merge", str(into), str(shard)]) == 0
    out = capsys.readouterr().out
    assert "4 records, 3 new, 1 already held" in out and "3 records appended" in out
    assert len(read_results(into)) == 5
    assert main(["experiment", "merge", str(into)]) == 2
    assert "expected the results file to append to" in capsys.readouterr().err


def test_the_shards_cut_off_runs_go_beside_the_merged_file_once(tmp_path, capsys):
    from planner.experiments.spec import attempts_path, read_attempts

    into = _write(tmp_path / "into.jsonl", RECORDS[:2])
    shards = [_write(tmp_path / f"s{i}.jsonl", RECORDS[2 + i : 3 + i]) for i in range(2)]
    cut = [
        {"id": RECORDS[5 + i]["id"], "after_s": 500.0 + i, "shards": 17, "machine": "NVIDIA H200"}
        for i in range(2)
    ]
    attempts_path(shards[0]).write_text(json.dumps(cut[0]) + "\n" + json.dumps(cut[1]) + "\n")
    attempts_path(shards[1]).write_text(json.dumps(cut[1]) + "\n{cut short\n")  # one also in s0
    assert main(["experiment", "merge", str(into), *map(str, shards)]) == 0
    assert (
        "2 records appended" in (out := capsys.readouterr().out) and "2 cut-off runs noted beside it" in out
    )
    assert read_attempts(into) == cut
    assert merge_results(into, shards)["attempts"] == 0 and read_attempts(into) == cut  # merged once
    # a shard cut off before any run ended left notes only: merged as RESULTS.jsonl.attempts or
    # as its results file's name
    alone = tmp_path / "s2.jsonl"
    late = {
        "id": RECORDS[7]["id"],
        "after_s": 388.0,
        "shards": 17,
        "machine": "NVIDIA H200",
        "checkpoint_step": 316,
    }
    attempts_path(alone).write_text(json.dumps(late) + "\n")
    assert merge_results(into, [attempts_path(alone)])["attempts"] == 1 and read_attempts(into) == [
        *cut,
        late,
    ]
    assert merge_results(into, [alone])["attempts"] == 0 and not alone.exists()
    with pytest.raises(InputError, match="s3.jsonl: no such results file"):
        merge_results(into, [tmp_path / "s3.jsonl.attempts"])
