"""train.results: metrics.json and timings.json are typed and versioned, read and written in one
place; `endosim upgrade-results` converts, once, the files written before the version existed."""

from __future__ import annotations

import json
import re

import pytest

from cli import main
from endosim import EndosimError
from train.results import (
    RESULTS_VERSION,
    VO_NAME,
    Evaluation,
    read_evaluation,
    read_timings,
    upgrade_results,
    write_evaluation,
    write_timings,
)

POSE = {"frames": 4, "groups": 1, "group_sizes": [4], "rot_mean": 0.5, "rot_errors": [0.25, 0.5, 0.5, 0.75],
        "trans_mean": 1.25, "rpe_rot_mean": 0.125, "rpe_rot_errors": [0.125, 0.125, 0.125], "rpe_steps": 3,
        "stride": 2}


def network() -> Evaluation:
    return Evaluation(checkpoint="runs/direct/seed_0/last.pt", method="direct", protocol="paper",
                      protocol_source="paper", scaling="sequence", trained_on=["data/subject_3"],
                      trained_camera="PINHOLE", half_fov_deg=50.0,
                      sequences={"subject_1": {"frames": 8, "camera": "PINHOLE", "depth_kind": "z",
                                               "depth": {"a1": 0.75, "scale": 2.0}, "pose": POSE}},
                      camera_note="", inference_fps=123.5)


def test_a_result_reads_back_as_it_was_written(tmp_path):
    for result in (network(), Evaluation(method="identity", step=[[1.0, 0, 0, 0]] * 4, stride=2,
                                         sequences={"s": {"frames": 8, "pose": POSE}}),
                   Evaluation(method=VO_NAME, sequences={"s": {"frames": 8, "pose": {**POSE, "tracked": 1.0}}})):
        path = write_evaluation(result, tmp_path)
        assert path == tmp_path / "metrics.json"
        assert read_evaluation(path) == result == read_evaluation(tmp_path)
        saved = json.loads(path.read_text())
        assert next(iter(saved)) == "version" and saved["version"] == RESULTS_VERSION
        assert None not in saved.values()           # a field not set is not written
    write_timings({"direct seed 0": 12.5}, tmp_path / "timings.json")
    assert read_timings(tmp_path / "timings.json") == {"direct seed 0": 12.5}


def test_a_reader_refuses_another_version_or_none_naming_the_file(tmp_path):
    path = write_evaluation(network(), tmp_path)
    saved = json.loads(path.read_text())
    for version, message in ((None, r"no results version \(expected 1\).*upgrade-results"),
                             (2, "results version 2, expected 1"), ("1", "results version '1', expected 1")):
        obj = {k: v for k, v in saved.items() if k != "version"}
        if version is not None:
            obj["version"] = version
        path.write_text(json.dumps(obj))
        with pytest.raises(EndosimError, match=f"^{re.escape(str(path))}: {message}") as e:
            read_evaluation(path)
        assert "\n" not in str(e.value)
    timings = tmp_path / "timings.json"
    timings.write_text('{"direct seed 0": 12.5}\n')
    with pytest.raises(EndosimError, match=f"^{re.escape(str(timings))}: no results version"):
        read_timings(timings)


def test_a_reader_refuses_what_is_not_laid_out_as_a_result(tmp_path):
    path = tmp_path / "metrics.json"
    for obj, message in (({"version": 1, "sequences": {}}, "needs a \"method\" string"),
                         ({"version": 1, "method": "m", "sequences": {}, "extra": 1}, "unknown field 'extra'"),
                         ({"version": 1, "method": "m", "sequences": {"s": {"pose": {}, "x": 0}}},
                          "sequence 's' has an unknown field 'x'"),
                         ({"version": 1, "method": "m", "sequences": {}, "stride": "2"}, "stride is str '2', not int")):
        path.write_text(json.dumps(obj))
        with pytest.raises(EndosimError, match=message):
            read_evaluation(path)
    path.write_text("{")
    with pytest.raises(EndosimError, match="not readable JSON"):
        read_evaluation(path)


def old_files(root):
    """An ablation's files as endosim wrote them before results were versioned (commit 588b0d7):
    the same layout without `version`; the baselines written by json.dumps (NaN for nan),
    timings.json a flat {run: seconds}."""
    from train.results import json_text
    net = {k: v for k, v in network().to_dict().items() if k != "version"}
    files = {root / "eval" / "direct" / "seed_0" / "subject_1" / "metrics.json": json_text(net),
             root / "eval" / "vo" / "subject_1" / "metrics.json":
                 json_text({"method": VO_NAME, "sequences": {"subject_1": {"frames": 8, "pose": POSE}}}),
             root / "eval" / "baselines" / "subject_1" / "identity" / "metrics.json":
                 json.dumps({"method": "identity", "step": [[1.0, 0.0, 0.0, 0.0]] * 4, "stride": 2,
                             "sequences": {"subject_1": {"frames": 8, "pose": {**POSE, "rpe_rot_mean": float("nan")}}}},
                            indent=2),
             root / "timings.json": json.dumps({"direct seed 0": 12.5}, indent=2) + "\n"}
    for path, text in files.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return files


def test_upgrade_results_converts_old_files_in_place_and_a_second_run_changes_nothing(tmp_path, capsys):
    files = old_files(tmp_path / "abl")
    assert main(["upgrade-results", str(tmp_path / "abl")]) == 0
    assert "4 file(s) converted to results version 1, 0 already at it" in capsys.readouterr().out
    for path, text in files.items():
        if path.name == "timings.json":
            assert read_timings(path) == json.loads(text)
            continue
        old, new = json.loads(text), json.loads(path.read_text())
        assert new.pop("version") == RESULTS_VERSION
        assert json.dumps(new, sort_keys=True) == json.dumps(old, sort_keys=True).replace("NaN", "null")
        assert list(new) == list(old)                     # the keys in their order: only the version added
        read_evaluation(path)
    after = {p: p.read_bytes() for p in files}
    assert main(["upgrade-results", str(tmp_path / "abl")]) == 0
    assert "0 file(s) converted to results version 1, 4 already at it" in capsys.readouterr().out
    assert {p: p.read_bytes() for p in files} == after
    assert not list((tmp_path / "abl").rglob("*.tmp*"))


def test_upgrade_results_refuses_a_folder_with_nothing_to_convert_and_writes_nothing_on_a_bad_file(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["upgrade-results", str(tmp_path / "empty")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "holds no metrics.json or timings.json: nothing to convert" in err
    assert main(["upgrade-results", str(tmp_path / "missing")]) == 1
    assert "no such folder" in capsys.readouterr().err
    files = old_files(tmp_path / "abl")
    future = tmp_path / "abl" / "eval" / "vo" / "subject_2" / "metrics.json"
    future.parent.mkdir(parents=True)
    future.write_text(json.dumps({"version": 99, "method": VO_NAME, "sequences": {}}))
    with pytest.raises(EndosimError, match=f"{re.escape(str(future))}: results version 99, expected 1"):
        upgrade_results(tmp_path / "abl")
    assert all(p.read_text() == text for p, text in files.items())     # checked first: nothing converted
