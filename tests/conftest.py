"""Shared fixtures: the bundled tasks and small helpers."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SPACECRAFT = ROOT / "assets" / "spacecraft"


@pytest.fixture
def example_task_dict() -> dict:
    return json.loads((SPACECRAFT / "example-L4.task.json").read_text())


@pytest.fixture
def example_plan_dict() -> dict:
    return json.loads((SPACECRAFT / "example-L4.plan.json").read_text())


def mutate(data: dict, fn) -> dict:
    out = copy.deepcopy(data)
    fn(out)
    return out


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small-tensor training is fastest, and steady on a loaded machine, with one intra-op thread."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
