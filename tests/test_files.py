import json

import pytest

from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import (
    load_task,
    plan_from_dict,
    task_from_dict,
    task_to_dict,
    write_json_atomic,
)
from tests.conftest import SPACECRAFT, mutate


def test_example_task_and_plan_agree_with_the_checker(example_task_dict, example_plan_dict):
    task = task_from_dict(example_task_dict)
    plan = plan_from_dict(example_plan_dict)
    assert task.num_modules == 4 and task.lower_bound() == 3
    result = check_plan(task, plan)
    assert result.ok, result.message
    assert result.unsatisfied == 0 and result.moves_applied == 3


def test_task_round_trip(example_task_dict):
    task = task_from_dict(example_task_dict)
    assert task_from_dict(task_to_dict(task)) == task


@pytest.mark.parametrize("name", ["default16", "station16", "line6", "tee8", "example-L4"])
def test_bundled_tasks_are_valid(name):
    task = load_task(SPACECRAFT / f"{name}.task.json")
    assert task.name == name and task.lower_bound() > 0


def test_default_spacecraft_is_paper_like():
    task = load_task(SPACECRAFT / "default16.task.json")
    types = set(task.initial.types)
    assert task.num_modules == 16
    assert {"core", "power", "propulsion", "communication", "camera"} <= types
    assert 12 <= task.lower_bound() <= 20


def _set(path, value):
    def fn(d):
        obj = d
        for key in path[:-1]:
            obj = obj[key]
        obj[path[-1]] = value

    return fn


def _delete(path):
    def fn(d):
        obj = d
        for key in path[:-1]:
            obj = obj[key]
        del obj[path[-1]]

    return fn


IDENT = ["+x", "+y", "-x", "-y", "+z", "-z"]
CASES = [
    (_set(["format"], "recon-task/2"), "unsupported format tag 'recon-task/2'"),
    (_delete(["modules"]), "missing field 'modules'"),
    (_delete(["modules", 1, "cell"]), "modules\\[1\\]: missing field 'cell'"),
    (_set(["modules", 1, "cell"], [1, 0]), "module 1: cell must be a list of 3 integers"),
    (_set(["modules", 1, "cell"], [1, 0, 0.5]), "module 1: cell must be a list of 3 integers"),
    (_set(["modules", 1, "cell"], [1, True, 0]), "module 1: cell must be a list of 3 integers"),
    (_set(["modules", 1, "cell"], [10**9, 0, 0]), "absurd coordinate"),
    (_set(["modules", 2, "id"], 1), "duplicate module id 1"),
    (_set(["modules", 2, "cell"], [1, 0, 0]), "modules: two entries share cell \\[1, 0, 0\\]"),
    (_set(["modules", 0, "id"], 9), "no anchor: module 0 is missing"),
    (_set(["modules", 0, "cell"], [0, 0, 5]), "anchor module 0 must sit at \\[0, 0, 0\\]"),
    (_set(["modules", 1, "faces"], ["+x", "+y", "-x", "-y", "+z"]), "module 1: faces must be a list of 6"),
    (_set(["modules", 1, "faces"], ["+x", "+y", "-x", "-y", "+w", "-z"]), "unknown direction '\\+w'"),
    (
        _set(["modules", 1, "faces"], ["+x", "+y", "+x", "-y", "+z", "-z"]),
        "must point in opposite directions",
    ),
    (_set(["modules", 1, "faces"], ["+x", "+y", "-x", "-y", "-z", "+z"]), "left-handed"),
    (_set(["modules", 2, "cell"], [5, 0, 0]), "initial configuration is not face-connected"),
    (_set(["target", 1, "cell"], [0, 0, 3]), "target configuration is not face-connected"),
    (_set(["target", 1, "type"], "camera"), "module types of initial and target differ"),
    (_set(["target", 0, "type"], "power"), "module types of initial and target differ"),
    (_set(["target", 0, "faces"], ["+y", "-x", "-y", "+x", "+z", "-z"]), "the target moves the anchor"),
    (_set(["target", 3, "cell"], [0, 0, 1]), "target: two entries share cell"),
    (_set(["modules", 1, "type"], ""), "type must be a non-empty string"),
]


@pytest.mark.parametrize(("mutation", "message"), CASES)
def test_validation_refuses_bad_tasks_with_one_line(example_task_dict, mutation, message):
    with pytest.raises(ReconError, match=message) as info:
        task_from_dict(mutate(example_task_dict, mutation))
    assert "\n" not in str(info.value)


def test_target_moving_the_anchor_cell_is_refused(example_task_dict):
    def swap(d):
        d["target"][0]["cell"], d["target"][3]["cell"] = [1, 0, 0], [0, 0, 0]
        d["target"][3]["type"], d["target"][0]["type"] = "camera", "core"

    with pytest.raises(ReconError, match="the target moves the anchor"):
        task_from_dict(mutate(example_task_dict, swap))


def test_bad_json_and_missing_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ReconError, match="invalid JSON at line 1"):
        load_task(bad)
    with pytest.raises(ReconError, match="no such file"):
        load_task(tmp_path / "missing.json")


def test_plan_structure_errors(example_plan_dict):
    with pytest.raises(ReconError, match="move 1: missing field 'face'"):
        plan_from_dict(mutate(example_plan_dict, _delete(["moves", 1, "face"])))
    with pytest.raises(ReconError, match="move 0: module must be an integer"):
        plan_from_dict(mutate(example_plan_dict, _set(["moves", 0, "module"], "2")))
    with pytest.raises(ReconError, match="unsupported format tag"):
        plan_from_dict(mutate(example_plan_dict, _set(["format"], "recon-task/1")))


def test_atomic_write_leaves_no_temp_files(tmp_path):
    target = tmp_path / "sub" / "x.json"
    write_json_atomic(target, {"a": 1})
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in target.parent.iterdir()] == ["x.json"]


def test_atomic_write_gives_the_mode_of_a_plain_open(tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        write_json_atomic(tmp_path / "x.json", {"a": 1})
        (tmp_path / "plain.json").write_text("{}")
    finally:
        os.umask(old)
    mode = stat.S_IMODE((tmp_path / "x.json").stat().st_mode)
    assert mode == stat.S_IMODE((tmp_path / "plain.json").stat().st_mode) == 0o644
