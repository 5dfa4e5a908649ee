"""A compact replay buffer of batched ``SpacecraftReconfig-v1`` transitions (used by ``baselines/sac.py``).

Observations are stored in the env's compact form (``move_mask`` (N*N*6) instead of the flat
N*N*6*24 ``action_mask``), with the legality bits packed 8 per byte and the integer fields narrowed to
int16, so a transition of a 16-module task takes about 1 KB (obs and next obs): the paper's 4.8e5
transitions fit in about 0.5 GB. Sampling unpacks back to the env's dtypes (long / bool).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from maniskill_recon.model.files import write_bytes_atomic
from maniskill_recon.policies.expert import ObsBatch

INT_KEYS = ("cells", "orientations", "types", "target_cells", "target_types", "target_orientations")
BOOL_KEYS = ("satisfied",)
_BITS = 1 << torch.arange(8, dtype=torch.uint8)


def pack_bits(mask: torch.Tensor) -> torch.Tensor:
    """(B, L) bool -> (B, ceil(L / 8)) uint8."""
    b, n = mask.shape
    padded = torch.zeros(b, -(-n // 8) * 8, dtype=torch.uint8, device=mask.device)
    padded[:, :n] = mask
    return (padded.view(b, -1, 8) * _BITS.to(mask.device)).sum(-1, dtype=torch.uint8)


def unpack_bits(packed: torch.Tensor, n: int) -> torch.Tensor:
    """(B, ceil(L / 8)) uint8 -> (B, L) bool."""
    bits = (packed[..., None] & _BITS.to(packed.device)) != 0
    return bits.flatten(1)[:, :n]


class ReplayBuffer:
    """Ring buffer of (obs, action, reward, next_obs, terminated) for one module count ``n``.

    ``terminated`` (not ``done``): a truncated episode is bootstrapped from its last observation, so
    the caller stores that observation (with its move mask) as ``next_obs``.
    """

    def __init__(self, capacity: int, n: int, faces: int = 6) -> None:
        self.capacity, self.n, self.mask_len = capacity, n, n * n * faces
        self.pos = self.size = 0
        shapes = {
            "cells": (n, 3),
            "orientations": (n,),
            "types": (n,),
            "target_cells": (n, 3),
            "target_types": (n,),
            "target_orientations": (n,),
        }
        # uninitialised (only rows < size are ever read): a large buffer costs memory as it fills
        self.data: dict[str, torch.Tensor] = {}
        for prefix in ("", "next_"):
            for k, shape in shapes.items():
                self.data[prefix + k] = torch.empty(capacity, *shape, dtype=torch.int16)
            self.data[prefix + "satisfied"] = torch.empty(capacity, n, dtype=torch.bool)
            self.data[prefix + "move_mask"] = torch.empty(capacity, -(-self.mask_len // 8), dtype=torch.uint8)
        self.data["actions"] = torch.empty(capacity, dtype=torch.long)
        self.data["rewards"] = torch.empty(capacity)
        self.data["terminated"] = torch.empty(capacity)

    def __len__(self) -> int:
        return self.size

    def _put(self, rows: torch.Tensor, obs: ObsBatch, prefix: str) -> None:
        for k in INT_KEYS:
            v = obs[k]
            if v.numel() and (v.min() < -32768 or v.max() > 32767):
                raise ValueError(f"{k}: values do not fit int16")
            self.data[prefix + k][rows] = v.to(torch.int16).cpu()
        self.data[prefix + "satisfied"][rows] = obs["satisfied"].bool().cpu()
        self.data[prefix + "move_mask"][rows] = pack_bits(obs["move_mask"].bool().flatten(1)).cpu()

    def add(
        self,
        obs: ObsBatch,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        next_obs: ObsBatch,
        terminated: torch.Tensor,
    ) -> None:
        """Add a batch of B transitions (B <= capacity)."""
        b = len(actions)
        rows = (self.pos + torch.arange(b)) % self.capacity
        self._put(rows, obs, "")
        self._put(rows, next_obs, "next_")
        self.data["actions"][rows] = actions.long().cpu()
        self.data["rewards"][rows] = rewards.float().cpu()
        self.data["terminated"][rows] = terminated.float().cpu()
        self.pos = (self.pos + b) % self.capacity
        self.size = min(self.size + b, self.capacity)

    def _get(self, idx: torch.Tensor, prefix: str) -> ObsBatch:
        obs = {k: self.data[prefix + k][idx].long() for k in INT_KEYS}
        obs["satisfied"] = self.data[prefix + "satisfied"][idx]
        obs["move_mask"] = unpack_bits(self.data[prefix + "move_mask"][idx], self.mask_len)
        return obs

    def sample(
        self, batch_size: int, generator: torch.Generator | None = None
    ) -> tuple[ObsBatch, torch.Tensor, torch.Tensor, ObsBatch, torch.Tensor]:
        """(obs, actions, rewards, next_obs, terminated), uniformly with replacement."""
        idx = torch.randint(self.size, (batch_size,), generator=generator)
        return (
            self._get(idx, ""),
            self.data["actions"][idx],
            self.data["rewards"][idx],
            self._get(idx, "next_"),
            self.data["terminated"][idx],
        )

    # -- persistence -------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> None:
        """Atomically write the filled rows (safetensors)."""
        tensors = {k: v[: self.size].contiguous() for k, v in self.data.items()}
        meta = {"pos": str(self.pos), "size": str(self.size), "n": str(self.n)}
        write_bytes_atomic(Path(path), st_save(tensors, metadata=meta))

    def load(self, path: str | os.PathLike[str]) -> None:
        from safetensors import safe_open

        raw = Path(path).read_bytes()
        with safe_open(str(path), "pt") as f:
            meta = f.metadata()
        if int(meta["n"]) != self.n:
            raise ValueError(f"{path}: buffer of {meta['n']} modules, expected {self.n}")
        size = min(int(meta["size"]), self.capacity)
        for k, v in st_load(raw).items():
            self.data[k][:size] = v[:size]
        self.size, self.pos = size, int(meta["pos"]) % self.capacity
