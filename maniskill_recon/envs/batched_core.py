"""Batched, device-agnostic torch kernels of the lattice model: legality masks, moves, satisfaction.

Shapes: B spacecraft, N modules each. ``cells`` (B, N, 3) long, ``orient`` (B, N) long. Every
function here is a pure tensor computation with no Python loop over B, so the same code runs on the
CPU or a CUDA device; the property tests check it against :mod:`maniskill_recon.model` on random states.
"""

from __future__ import annotations

import torch

from maniskill_recon.model.orientation import DIRECTION_VECTORS, ROTATION_FACES_ARRAY


class LatticeKernels:
    """Constant tables on one device, and the batched kernels that use them."""

    def __init__(self, n: int, device: torch.device | str = "cpu") -> None:
        self.n = n
        self.device = torch.device(device)
        self.rot_faces = torch.as_tensor(ROTATION_FACES_ARRAY, device=self.device)  # (24, 6)
        self.dir_vec = torch.as_tensor(DIRECTION_VECTORS, device=self.device)  # (6, 3)
        # cells are packed into one integer key; coordinates stay within +-(N+1) of the anchor
        self.offset = n + 2
        self.span = 2 * n + 5
        self.dir_key = self._pack(self.dir_vec, offset=0)  # key change of a unit step, by direction
        eye = torch.eye(n, dtype=torch.bool, device=self.device)
        self.not_eye = ~eye
        # row i of the reachability matrix never contains i; row 0 (deleting the anchor) stays empty
        self.keep = self.not_eye.to(torch.float32)
        self.keep[0, :] = 0.0
        self.module_index = torch.arange(n, device=self.device)

    def _pack(self, cells: torch.Tensor, offset: int | None = None) -> torch.Tensor:
        off = self.offset if offset is None else offset
        c = cells + off
        return (c[..., 0] * self.span + c[..., 1]) * self.span + c[..., 2]

    def keys(self, cells: torch.Tensor) -> torch.Tensor:
        """(B, N) packed cell keys."""
        return self._pack(cells)

    def world_dirs(self, orient: torch.Tensor) -> torch.Tensor:
        """(B, N, 6) world direction index of each module's local faces."""
        return self.rot_faces[orient]

    def occupancy(self, cells: torch.Tensor, orient: torch.Tensor) -> torch.Tensor:
        """(B, Nm, Nj, 6) bool: module m sits in the cell next to module j across j's local face k.

        Laid out with m first so that the mask (i, j, k) reads it contiguously.
        """
        keys = self.keys(cells)
        dest = keys[:, :, None] + self.dir_key[self.world_dirs(orient)]  # (B, Nj, 6)
        return keys[:, :, None, None] == dest[:, None, :, :]

    def removable(self, adj: torch.Tensor) -> torch.Tensor:
        """(B, N) bool: the structure without module i is connected (never true for the anchor i = 0).

        For every i at once, reachability from the anchor (row i of ``reach``) grows through ``adj``
        with i deleted until it stops changing: at most N - 1 rounds, usually the structure's radius.
        """
        b, n, _ = adj.shape
        reach = torch.zeros(b, n, n, dtype=torch.float32, device=adj.device)
        reach[:, 1:, 0] = 1.0
        for rnd in range(n):
            # reach + reach @ adj, capped at 1; row i never takes i itself, row 0 stays empty
            grown = torch.baddbmm(reach, reach, adj).clamp_(max=1.0).mul_(self.keep)
            if rnd % 2 == 1 and torch.equal(grown, reach):
                break
            reach = grown
        return reach.sum(-1) == n - 1

    def move_mask(self, cells: torch.Tensor, orient: torch.Tensor) -> torch.Tensor:
        """(B, N, N, 6) bool: move (i, j, k) is legal (for any orientation).

        Legal iff i is removable, i != j, and the destination next to j across k is empty or holds
        only i itself: ``count(j, k) == [i is there]``.
        """
        occ = self.occupancy(cells, orient)  # (B, Nm, Nj, 6)
        adj = occ.sum(-1, dtype=torch.float32)  # (B, Nm, Nj): faces are distinct, so 0/1; symmetric
        rem = self.removable(adj)
        count = occ.sum(1, dtype=torch.uint8)  # (B, Nj, 6)
        allowed = rem[:, :, None, None] & self.not_eye[None, :, :, None]  # (B, Ni, Nj, 1)
        return torch.logical_and(count[:, None] == occ, allowed)

    def adjacency(self, cells: torch.Tensor) -> torch.Tensor:
        """(B, N, N) bool face-adjacency (for tests and analysis; the mask derives it from occupancy)."""
        return (cells[:, :, None, :] - cells[:, None, :, :]).abs().sum(-1) == 1

    def satisfied(
        self,
        cells: torch.Tensor,
        orient: torch.Tensor,
        t_keys: torch.Tensor,
        t_orient: torch.Tensor,
        type_match: torch.Tensor,
        any_orientation: int,
    ) -> torch.Tensor:
        """(B, E) bool: target entry e holds a module of its type (and orientation unless any)."""
        keys = self.keys(cells)
        here = t_keys[:, :, None] == keys[:, None, :]  # (B, E, N)
        o_ok = (t_orient[:, :, None] == any_orientation) | (t_orient[:, :, None] == orient[:, None, :])
        return (here & type_match & o_ok).any(-1)
