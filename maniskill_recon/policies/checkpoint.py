"""Checkpoints: model weights as safetensors plus a small JSON sidecar with the class and config.

``save_checkpoint(model, "run/policy.safetensors")`` writes ``run/policy.safetensors`` (the learned
parameters only; constant tables are non-persistent buffers) and ``run/policy.json``::

    {"format": "maniskill-recon-policy/1", "class": "SequencePolicy", "config": {...},
     "sha256": "<of the weights file>", "extra": {...}}

Both files are written atomically (temp file in the same folder, fsync, ``os.replace``), so a crash
never leaves a half-written file. The sidecar is written last and names the weights' hash, so a
weights file without its matching sidecar (a crash between the two renames) is detected on load.
safetensors holds no code, so loading is as safe as ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load, save
from torch import nn

from maniskill_recon.model.files import write_bytes_atomic
from maniskill_recon.policies.network import Discriminator, NetConfig, SequencePolicy

FORMAT = "maniskill-recon-policy/1"
MODEL_CLASSES: dict[str, type[nn.Module]] = {"SequencePolicy": SequencePolicy, "Discriminator": Discriminator}


def sidecar_path(path: str | os.PathLike[str]) -> Path:
    """``x/policy.safetensors`` -> ``x/policy.json``."""
    return Path(path).with_suffix(".json")


def save_checkpoint(
    model: nn.Module, path: str | os.PathLike[str], extra: dict[str, Any] | None = None
) -> Path:
    """Write ``model``'s weights to ``path`` (safetensors) and its sidecar; returns the weights path.

    ``model`` must be one of :data:`MODEL_CLASSES` (it needs a ``config`` to be rebuilt); ``extra`` is
    any JSON-serialisable metadata (training step, task name, scores).
    """
    name = type(model).__name__
    if name not in MODEL_CLASSES:
        raise TypeError(f"cannot checkpoint a {name} (known: {', '.join(MODEL_CLASSES)})")
    path = Path(path)
    tensors = {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}
    data = save(tensors, metadata={"format": FORMAT, "class": name})
    write_bytes_atomic(path, data)
    meta = {
        "format": FORMAT,
        "class": name,
        "config": asdict(model.config),  # type: ignore[arg-type]
        "sha256": hashlib.sha256(data).hexdigest(),
        "torch": torch.__version__,
        "extra": extra or {},
    }
    write_bytes_atomic(sidecar_path(path), (json.dumps(meta, indent=1, sort_keys=True) + "\n").encode())
    return path


def load_state(path: str | os.PathLike[str]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(state dict, sidecar metadata) of a checkpoint; checks the format and the weights' hash."""
    path = Path(path)
    meta = json.loads(sidecar_path(path).read_text())
    if meta.get("format") != FORMAT:
        raise ValueError(f"{sidecar_path(path)}: not a {FORMAT} sidecar (format {meta.get('format')!r})")
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() != meta["sha256"]:
        raise ValueError(f"{path}: weights do not match the hash in {sidecar_path(path).name}")
    return load(data), meta


def load_checkpoint(
    path: str | os.PathLike[str], device: str | torch.device = "cpu"
) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the saved model (class and config from the sidecar), load its weights strictly.

    Returns (model in eval mode on ``device``, sidecar metadata).
    """
    state, meta = load_state(path)
    cls = MODEL_CLASSES.get(meta["class"])
    if cls is None:
        raise ValueError(f"{path}: unknown model class {meta['class']!r}")
    model = cls(NetConfig(**meta["config"]))
    model.load_state_dict(state, strict=True)
    return model.to(device).eval(), meta
