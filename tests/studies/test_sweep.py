"""Sweeps: stable keys, resuming after an interruption, per-point failures, the Dask path."""

import json
import math

import pytest

from focalstack.errors import FocalstackError
from focalstack.studies.sweep import load_records, point_key, point_path, points_dir, read_record, run_sweep

POINTS = [{"solver": s, "iterations": k, "lam": lam}
          for s in ("gd", "cg") for k in (5, 25) for lam in (0.0, 1e-3)] + [{"solver": "direct", "iterations": 1,
                                                                             "lam": 1e-2}]


def damped(point):
    """A deterministic stand-in for a reconstruction: a number from every parameter."""
    error = math.exp(-point["iterations"] / (10 if point["solver"] == "gd" else 3)) + point["lam"]
    return {"max_re": error, "label": f"{point['solver']}-{point['iterations']}"}


def fragile(point):
    if point["solver"] == "cg" and point["iterations"] == 25 and point["lam"] == 0.0:
        raise ValueError("step size 3.2 exceeds 2/L = 1.9: the iteration diverges")
    return damped(point)


def not_a_dict(point):
    return [point["iterations"]]


def test_point_key_is_stable_and_canonical():
    a = {"solver": "gd", "iterations": 25, "lam": 0.001, "grid": (3, 4)}
    b = {"grid": [3, 4], "lam": 1e-3, "iterations": 25, "solver": "gd"}
    assert point_key(a) == point_key(b)
    # Fixed by the SHA-256 of the canonical JSON, not by the process (no hash randomisation).
    assert point_key({"n": 1}) == "2bfd14f43d17fc7c"
    assert point_key({"n": 1}) != point_key({"n": 1.0}) != point_key({"n": 2})


def test_resumed_sweep_equals_uninterrupted(tmp_path):
    interrupted, whole = tmp_path / "interrupted", tmp_path / "whole"
    first = run_sweep("demo", damped, POINTS[:3], interrupted, scheduler="sync", progress=False)
    assert (first.ran, first.skipped) == (3, 0)
    done_before = {p.name: p.read_text() for p in points_dir(interrupted).glob("*.json")}
    # An interrupted atomic write leaves only a hidden temporary file: it must not count as done.
    (points_dir(interrupted) / f".{point_key(POINTS[3])}.json.x.tmp.json").write_text("{trunc")
    resumed = run_sweep("demo", damped, POINTS, interrupted, scheduler="sync", progress=False)
    assert (resumed.ran, resumed.skipped) == (len(POINTS) - 3, 3)
    for name, text in done_before.items():  # finished points were not recomputed
        assert (points_dir(interrupted) / name).read_text() == text
    reference = run_sweep("demo", damped, POINTS, whole, scheduler="sync", progress=False)
    assert resumed.table() == reference.table()
    # Point order, not completion order, and exactly the parameters plus the results.
    assert [r["label"] for r in resumed.table()] == [f"{p['solver']}-{p['iterations']}" for p in POINTS]
    assert set(resumed.table()[0]) == {"solver", "iterations", "lam", "max_re", "label"}
    again = run_sweep("demo", damped, POINTS, interrupted, scheduler="sync", progress=False)
    assert again.ran == 0 and again.table() == reference.table()


def test_a_failing_point_is_reported_and_the_others_are_kept(tmp_path):
    result = run_sweep("fragile", fragile, POINTS, tmp_path, scheduler="sync", progress=False)
    assert len(result.failures) == 1 and len(result.records) == len(POINTS) - 1
    failure = result.failures[0]
    assert failure.point == {"solver": "cg", "iterations": 25, "lam": 0.0}
    assert failure.error == "ValueError: step size 3.2 exceeds 2/L = 1.9: the iteration diverges"
    assert "Traceback" in failure.traceback
    summary = result.failure_summary()
    assert "\n" not in summary and "1 of 9 points failed" in summary and "(iterations=25, lam=0.0, solver=cg)" in summary
    assert not point_path(tmp_path, failure.key).exists()
    error_file = points_dir(tmp_path) / f"{failure.key}.error.json"
    assert json.loads(error_file.read_text())["error"] == failure.error
    # The next run retries only the failed point, and its error file goes once it succeeds.
    retry = run_sweep("fragile", damped, POINTS, tmp_path, scheduler="sync", progress=False)
    assert (retry.ran, retry.skipped, retry.failures) == (1, len(POINTS) - 1, [])
    assert not error_file.exists()
    assert retry.table() == run_sweep("x", damped, POINTS, tmp_path / "ref", scheduler="sync",
                                      progress=False).table()


def test_a_result_that_is_not_a_dict_is_a_point_failure(tmp_path):
    result = run_sweep("bad", not_a_dict, POINTS[:2], tmp_path, scheduler="sync", progress=False)
    assert len(result.failures) == 2 and result.records == []
    assert "returned list, not a dict" in result.failures[0].error


@pytest.mark.parametrize("points, scheduler, message", [
    ([{"a": 1}, {"a": 1}], "sync", "points 0 and 1 are the same"),
    ([{"a": object()}], "sync", "not JSON-serialisable"),
    ([{"a": float("nan")}], "sync", "not JSON-serialisable"),
    ([{"a": 1}], "threads", "unknown scheduler 'threads'"),
])
def test_bad_sweeps_are_refused_in_one_line(tmp_path, points, scheduler, message):
    with pytest.raises(FocalstackError, match=message) as info:
        run_sweep("bad", damped, points, tmp_path, scheduler=scheduler, progress=False)
    assert "\n" not in str(info.value)


def test_a_tampered_point_file_is_refused(tmp_path):
    run_sweep("demo", damped, POINTS[:1], tmp_path, scheduler="sync", progress=False)
    path = point_path(tmp_path, point_key(POINTS[0]))
    record = json.loads(path.read_text())
    record["point"]["iterations"] = 6
    path.write_text(json.dumps(record))
    with pytest.raises(FocalstackError, match="key does not match its parameters"):
        read_record(path)
    path.write_text("{not json")
    with pytest.raises(FocalstackError, match="not a readable sweep point file"):
        load_records(tmp_path, POINTS[:1])


def test_local_cluster_gives_the_same_table_as_sync(tmp_path):
    """One real spawned Dask worker process, resuming a sweep started in-process."""
    run_sweep("demo", fragile, POINTS[:4], tmp_path / "dask", scheduler="sync", progress=False)
    dask = run_sweep("demo", fragile, POINTS, tmp_path / "dask", scheduler="local", n_workers=1, progress=False)
    assert (dask.ran, dask.skipped) == (len(POINTS) - 4, 4)
    assert [f.point for f in dask.failures] == [{"solver": "cg", "iterations": 25, "lam": 0.0}]
    sync = run_sweep("demo", fragile, POINTS, tmp_path / "sync", scheduler="sync", progress=False)
    assert dask.table() == sync.table()
    assert all(r["provenance"]["sweep"] == "demo" for r in dask.records)


def test_records_made_by_other_code_are_recomputed(tmp_path, monkeypatch, capsys):
    from focalstack.studies import sweep

    first = run_sweep("demo", damped, POINTS[:3], tmp_path, scheduler="sync", progress=False)
    now = sweep.code_version()
    assert set(now) == {"focalstack", "commit"} and all(r["code"] == now for r in first.records)
    # One record from an older commit, one from before records carried a code version.
    older = point_path(tmp_path, point_key(POINTS[0]))
    record = json.loads(older.read_text())
    record["code"] = {**now, "commit": "0" * 40}
    record["result"]["max_re"] = -1.0                      # a stale result that must not leak into the table
    older.write_text(json.dumps(record))
    unversioned = point_path(tmp_path, point_key(POINTS[1]))
    record = json.loads(unversioned.read_text())
    del record["code"]
    unversioned.write_text(json.dumps(record))
    assert [r["key"] for r in load_records(tmp_path, POINTS[:3])] == [point_key(POINTS[2])]
    capsys.readouterr()
    resumed = run_sweep("demo", damped, POINTS[:3], tmp_path, scheduler="sync", progress=True)
    assert (resumed.ran, resumed.stale, resumed.skipped) == (2, 2, 1)
    assert capsys.readouterr().err.count("made by other code") == 1
    assert resumed.table() == run_sweep("demo", damped, POINTS[:3], tmp_path / "ref", scheduler="sync",
                                        progress=False).table()
    # A new version of the package invalidates every point.
    monkeypatch.setattr(sweep, "code_version", lambda: {"focalstack": "9.9", "commit": None})
    upgraded = run_sweep("demo", damped, POINTS[:3], tmp_path, scheduler="sync", progress=False)
    assert (upgraded.ran, upgraded.stale) == (3, 3)
    assert all(r["code"] == {"focalstack": "9.9", "commit": None} for r in upgraded.records)
    # Records carry the driver's version, even from a worker that started after a commit.
    from focalstack.studies.sweep import run_point
    record = run_point(damped, POINTS[0], str(tmp_path / "w"), "demo", code={"focalstack": "9.9", "commit": "abc"})
    assert record["ok"] and record["record"]["code"] == {"focalstack": "9.9", "commit": "abc"}


def always_fails(point):
    raise ValueError(f"no result for {point['iterations']}")


def test_many_failures_are_summarised_in_one_short_line(tmp_path):
    from focalstack.studies.sweep import FAILURES_SHOWN

    result = run_sweep("broken", always_fails, POINTS, tmp_path, scheduler="sync", progress=False)
    summary = result.failure_summary()
    assert "\n" not in summary and f"{len(POINTS)} of {len(POINTS)} points failed" in summary
    assert summary.count("ValueError") == FAILURES_SHOWN
    assert f"and {len(POINTS) - FAILURES_SHOWN} more (points/*.error.json)" in summary
