"""How a checkpoint was trained: the list of stages in its sidecar (``extra["training"]``).

Every training script appends one *stage* to the record of the checkpoint it started from (its
``--init``), so a policy's sidecar tells its whole history, e.g. ``bc+gail+a3c`` reads::

    [{"algo": "bc", ...}, {"algo": "gail", ...}, {"algo": "a3c", ...}]

A stage names the algorithm, the seed, the env steps (or optimiser steps for BC), its learning rates,
the training distribution, the commit of the code, the ``--init`` it started from and the full
arguments of the run. :func:`method_name` joins the algorithms into the benchmark's method label.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

from maniskill_recon.policies.checkpoint import sidecar_path


def code_commit() -> str:
    """The repository's commit (``+dirty`` when tracked files differ), ``unknown`` outside git."""
    from maniskill_recon.bench.provenance import git_commit

    return git_commit()


def read_record(path: str | os.PathLike[str] | None) -> list[dict[str, Any]]:
    """The training record in ``path``'s sidecar ([] for None, or a checkpoint written before records)."""
    if path is None:
        return []
    meta = json.loads(sidecar_path(Path(path)).read_text())
    return list(meta.get("extra", {}).get("training", []))


def stage(
    algo: str,
    args: Any,
    steps: int,
    rates: dict[str, float],
    init: str | os.PathLike[str] | None = None,
    **details: Any,
) -> dict[str, Any]:
    """One stage: ``algo``, ``seed`` and ``args`` (a dataclass) of the run, ``steps`` done, ``rates``."""
    arg_dict = asdict(args) if is_dataclass(args) else dict(args)
    return {
        "algo": algo,
        "seed": arg_dict.get("seed"),
        "steps": int(steps),
        "rates": {k: float(v) for k, v in rates.items()},
        "task": arg_dict.get("task"),
        "init": None if init is None else str(init),
        "commit": code_commit(),
        "args": arg_dict,
        **details,
    }


def extend(init: str | os.PathLike[str] | None, new: dict[str, Any]) -> list[dict[str, Any]]:
    """The record of a run that started from ``init``: its stages, then ``new``."""
    return [*read_record(init), new]


def method_name(record: list[dict[str, Any]]) -> str:
    """``bc+gail+a3c`` from the record's algorithms, in order ("" for an empty record)."""
    return "+".join(s["algo"] for s in record)
