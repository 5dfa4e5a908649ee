"""Goal-conditioned, masked policy/value network and GAIL discriminator for ``SpacecraftReconfig-v1``.

In the spirit of the paper's Fig. 7 (state + target configuration in, masked softmax over moves out),
but relational, so that one set of weights serves any module count and any type names:

- Types enter only as equality tests (module type == target-entry type, module == module), never as
  an index, so renaming every type of a task leaves every input, and hence every output, unchanged.
- Geometry is relative to the anchor (cells are already anchor-relative in the observation) and
  orientations enter as rotation matrices, not as learned per-index embeddings of the task.
- Modules and target entries are embedded per element and mixed by attention whose logits and
  messages also see pairwise edge features (relative position, distance, same type, coincidence).
- A move (i, j, k, o) docks module i into the cell next to j across j's local face k. The network
  computes that destination cell exactly (no learning needed for lattice arithmetic), summarises it
  as a "slot" embedding s_jk, and scores the move bilinearly: logit(i, j, k) = <q(h_i), k(s_jk)>,
  with two weight channels chosen by whether i's type is the one the target wants at the slot.
- The orientation o is a conditional p(o | i, j, k) = softmax_o(<u(s_jk), e(R_o)> + g [o == required])
  over the same two channels, so the policy factorises exactly: p(a) = p(i, j, k) p(o | i, j, k).
  Sampling, log-probabilities and entropies never need the (B, N*N*6*24) tensor; only
  :meth:`SequencePolicy.policy_logits` builds it (for APIs that want flat logits).

Illegal moves get -inf; legality is read from ``move_mask`` (B, N*N*6) or ``action_mask`` (B, A).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from maniskill_recon.envs.action_layout import FACES
from maniskill_recon.model.orientation import (
    DIRECTION_VECTORS,
    NUM_ORIENTATIONS,
    ROTATION_FACES_ARRAY,
    ROTATION_MATRICES,
)

OBS_KEYS = ("cells", "orientations", "types", "target_cells", "target_types", "target_orientations",
            "satisfied", "action_mask", "move_mask")
ANY = NUM_ORIENTATIONS  # target_orientations value meaning "any orientation"
_EDGE = 6  # edge features: relative position (3), L1 distance, same type, adjacent / coincident


@dataclass(frozen=True)
class NetConfig:
    """Architecture hyper-parameters (saved in the checkpoint sidecar)."""

    dim: int = 64
    heads: int = 4
    layers: int = 2
    coord_scale: float = 4.0  # cells are divided by this; a scale, not a size limit


def as_batch(obs: Mapping[str, Any] | Sequence[Mapping[str, Any]], device: torch.device | str | None = None
             ) -> dict[str, torch.Tensor]:
    """Batched tensors from one env observation (numpy, unbatched), a list of them, or a batched dict."""
    if isinstance(obs, Sequence):
        keys = [k for k in OBS_KEYS if k in obs[0]]
        return {k: torch.stack([torch.as_tensor(np.asarray(o[k])) for o in obs]).to(device) for k in keys}
    batched = len(obs["cells"].shape) == 3
    out = {}
    for k in OBS_KEYS:
        if k in obs:
            v = torch.as_tensor(obs[k], device=device)
            out[k] = v if batched else v.unsqueeze(0)
    return out


def legal_moves(obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """(B, N, N, 6) bool legality of (i, j, k); legality never depends on the orientation."""
    b, n = obs["cells"].shape[:2]
    if "move_mask" in obs:
        return obs["move_mask"].reshape(b, n, n, FACES).bool()
    return obs["action_mask"].reshape(b, n, n, FACES, NUM_ORIENTATIONS)[..., 0].bool()


def split_actions(actions: torch.Tensor, n: int) -> tuple[torch.Tensor, ...]:
    """(i, j, k, o) of flat action indices (the layout of :mod:`maniskill_recon.envs.action_layout`)."""
    o = actions % NUM_ORIENTATIONS
    rest = actions // NUM_ORIENTATIONS
    return rest // (FACES * n), (rest // FACES) % n, rest % FACES, o


def mlp(i: int, h: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, h), nn.ReLU(), nn.Linear(h, o))


class Encoded(NamedTuple):
    """Encoder output plus the integer tensors the heads need for exact geometry."""

    modules: torch.Tensor  # (B, N, D)
    entries: torch.Tensor  # (B, E, D)
    cells: torch.Tensor  # (B, N, 3) long
    orient: torch.Tensor  # (B, N) long
    t_cells: torch.Tensor  # (B, E, 3) long
    t_orient: torch.Tensor  # (B, E) long, ANY = free
    same_type: torch.Tensor  # (B, N, E) bool
    satisfied: torch.Tensor  # (B, E) float


class RelationalAttention(nn.Module):
    """Multi-head attention whose logits get a per-head bias from edge features, and whose message
    also carries the attention-weighted edge features (so relative geometry reaches the values)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.edge_bias = nn.Linear(_EDGE, heads)
        self.edge_out = nn.Linear(heads * _EDGE, dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor, edge: torch.Tensor) -> torch.Tensor:
        b, nq, d = x.shape
        nk, h = ctx.shape[1], self.heads
        q = self.q(x).view(b, nq, h, d // h).transpose(1, 2)
        k, v = self.kv(ctx).view(b, nk, 2, h, d // h).permute(2, 0, 3, 1, 4)
        logits = q @ k.transpose(-1, -2) / math.sqrt(d // h) + self.edge_bias(edge).permute(0, 3, 1, 2)
        att = logits.softmax(-1)  # (B, H, Q, K)
        msg = (att @ v).transpose(1, 2).reshape(b, nq, d)
        emsg = torch.einsum("bhqk,bqkf->bqhf", att, edge).reshape(b, nq, h * _EDGE)
        return self.out(msg) + self.edge_out(emsg)


class Block(nn.Module):
    """Modules attend to modules and to target entries; entries attend to modules (pre-LN residual)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.ln_m, self.ln_e = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.mm, self.me, self.em = (RelationalAttention(dim, heads) for _ in range(3))
        self.ff_m = nn.Sequential(nn.LayerNorm(dim), mlp(dim, 2 * dim, dim))
        self.ff_e = nn.Sequential(nn.LayerNorm(dim), mlp(dim, 2 * dim, dim))

    def forward(self, hm: torch.Tensor, he: torch.Tensor, edges: tuple[torch.Tensor, ...]
                ) -> tuple[torch.Tensor, torch.Tensor]:
        m, e = self.ln_m(hm), self.ln_e(he)
        hm = hm + self.mm(m, m, edges[0]) + self.me(m, e, edges[1])
        he = he + self.em(e, m, edges[2])
        return hm + self.ff_m(hm), he + self.ff_e(he)


class RelationalEncoder(nn.Module):
    """Per-module and per-entry embeddings mixed by relational attention; size- and name-agnostic."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        self.config = config
        rot9 = torch.zeros(NUM_ORIENTATIONS + 1, 9)  # the extra row (ANY) is all zeros
        rot9[:NUM_ORIENTATIONS] = torch.as_tensor(ROTATION_MATRICES, dtype=torch.float32).reshape(-1, 9)
        # constant tables, not weights: non-persistent so checkpoints hold only learned parameters
        self.register_buffer("rot9", rot9, persistent=False)
        self.register_buffer("rot_faces", torch.as_tensor(ROTATION_FACES_ARRAY), persistent=False)
        self.register_buffer("dir_vec", torch.as_tensor(DIRECTION_VECTORS), persistent=False)
        d = config.dim
        self.embed_m = mlp(16, d, d)
        self.embed_e = mlp(16, d, d)
        self.blocks = nn.ModuleList(Block(d, config.heads) for _ in range(config.layers))

    def forward(self, obs: Mapping[str, torch.Tensor]) -> Encoded:
        s = self.config.coord_scale
        cells, t_cells = obs["cells"].long(), obs["target_cells"].long()
        orient, t_orient = obs["orientations"].long(), obs["target_orientations"].long()
        types, t_types = obs["types"].long(), obs["target_types"].long()
        sat = obs["satisfied"].bool()
        b, n = orient.shape
        at = (cells[:, :, None] == t_cells[:, None]).all(-1)  # (B, N, E) module n sits on entry e
        same = types[:, :, None] == t_types[:, None]  # (B, N, E): the only way entry types are seen
        same_mm = types[:, :, None] == types[:, None]
        anchor = torch.zeros(b, n, 1, device=cells.device)
        anchor[:, 0] = 1.0
        f = torch.Tensor.float
        xm = torch.cat([f(cells) / s, self.rot9[orient], anchor, f((at & sat[:, None]).any(-1, keepdim=True)),
                        f(at.any(-1, keepdim=True)), f((at & same).any(-1, keepdim=True))], -1)
        xe = torch.cat([f(t_cells) / s, self.rot9[t_orient], f(t_orient == ANY)[..., None], f(sat)[..., None],
                        f(at.any(1))[..., None], f((at & same).any(1))[..., None]], -1)
        rel_mm = f(cells[:, None] - cells[:, :, None])  # [q, k] = c_k - c_q
        d_mm = rel_mm.abs().sum(-1, keepdim=True)
        rel_me = f(t_cells[:, None] - cells[:, :, None])  # (B, N, E, 3)
        d_me = rel_me.abs().sum(-1, keepdim=True)
        e_mm = torch.cat([rel_mm / s, d_mm / s, f(same_mm)[..., None], f(d_mm == 1)], -1)
        e_me = torch.cat([rel_me / s, d_me / s, f(same)[..., None], f(at)[..., None]], -1)
        e_em = torch.cat([-rel_me / s, d_me / s, f(same)[..., None], f(at)[..., None]], -1).transpose(1, 2)
        hm, he = self.embed_m(xm), self.embed_e(xe)
        for block in self.blocks:
            hm, he = block(hm, he, (e_mm, e_me, e_em))
        return Encoded(hm, he, cells, orient, t_cells, t_orient, same, f(sat))


class PolicyOutput(NamedTuple):
    """The factorised policy: p(i, j, k) from ``move_logits``, p(o | i, j, k) from ``orient_logp[c]``
    with channel c = ``type_match[i, j, k]``."""

    move_logits: torch.Tensor  # (B, N, N, 6), -inf where illegal
    orient_logp: torch.Tensor  # (2, B, N, 6, 24) log p(o | j, k, channel)
    type_match: torch.Tensor  # (B, N, N, 6) bool: the target wants i's type in slot (j, k)
    dest: torch.Tensor  # (B, N, 6, 3) long destination cell of slot (j, k)
    mask: torch.Tensor  # (B, N, N, 6) bool legality
    value: torch.Tensor  # (B,)


class SequencePolicy(nn.Module):
    """Actor-critic over ``SpacecraftReconfig-v1`` observations of any module count."""

    def __init__(self, config: NetConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or NetConfig()
        d = config.dim
        self.encoder = RelationalEncoder(config)
        self.slot = mlp(2 * d + 8, d, d)
        self.move_q = nn.Linear(d, 2 * d)  # two channels: type mismatch / type match
        self.move_k = nn.Linear(d, 2 * d)
        self.flag_bias = nn.Parameter(torch.zeros(2))  # logit bonus for (type match, in-place move)
        self.orient_emb = nn.Linear(9, d)
        self.orient_q = nn.Linear(d, 2 * d)
        self.orient_match = nn.Parameter(torch.zeros(2))  # bonus for the target's orientation, per channel
        self.value_head = mlp(2 * d + 1, d, 1)

    def forward(self, obs: Mapping[str, torch.Tensor]) -> PolicyOutput:
        enc = self.encoder(obs)
        hm, he, cells = enc.modules, enc.entries, enc.cells
        b, n, d = hm.shape
        dvec = self.encoder.dir_vec[self.encoder.rot_faces[enc.orient]]  # (B, N, 6, 3) world step of face k
        dest = cells[:, :, None] + dvec
        match = (dest[:, :, :, None] == enc.t_cells[:, None, None]).all(-1)  # (B, Nj, 6, E)
        occ = (dest[:, :, :, None] == cells[:, None, None]).all(-1)  # (B, Nj, 6, Ni)
        matchf = match.float()
        is_target = match.any(-1, keepdim=True)
        slot_in = torch.cat([hm[:, :, None].expand(-1, -1, FACES, -1), torch.einsum("bjke,bed->bjkd", matchf, he),
                             dvec.float(), dest.float() / self.config.coord_scale, is_target.float(),
                             occ.any(-1, keepdim=True).float()], -1)
        slot = self.slot(slot_in)  # (B, N, 6, D)
        tm = torch.einsum("bie,bjke->bijk", enc.same_type.float(), matchf) > 0.5
        in_place = occ.permute(0, 3, 1, 2)  # (B, Ni, Nj, 6): the slot is i's own cell (a re-orientation)
        q = self.move_q(hm).view(b, n, 2, d)
        k = self.move_k(slot).view(b, n * FACES, 2, d)
        scores = torch.einsum("bicd,bxcd->cbix", q, k).view(2, b, n, n, FACES) / math.sqrt(d)
        move = torch.where(tm, scores[1], scores[0]) + self.flag_bias[0] * tm + self.flag_bias[1] * in_place
        mask = legal_moves(obs)
        # a state with no legal move at all (only N = 1) would give NaNs; fall back to uniform there
        mask = mask | ~mask.flatten(1).any(1)[:, None, None, None]
        move = move.masked_fill(~mask, float("-inf"))
        e_o = self.orient_emb(self.encoder.rot9[:NUM_ORIENTATIONS])  # (24, D) from rotation matrices
        ol = torch.einsum("bjkcd,od->cbjko", self.orient_q(slot).view(b, n, FACES, 2, d), e_o) / math.sqrt(d)
        req = torch.where(is_target[..., 0], (match.long() * enc.t_orient[:, None, None]).sum(-1), ANY)
        eq = (req[..., None] == torch.arange(NUM_ORIENTATIONS, device=req.device)).float()
        ol = ol + self.orient_match[:, None, None, None, None] * eq
        pooled = torch.cat([hm.mean(1), he.mean(1), enc.satisfied.mean(1, keepdim=True)], -1)
        value = self.value_head(pooled).squeeze(-1)
        return PolicyOutput(move, ol.log_softmax(-1), tm, dest, mask, value)

    # -- the policy API ----------------------------------------------------------------------
    def policy_logits(self, obs: Mapping[str, torch.Tensor], out: PolicyOutput | None = None) -> torch.Tensor:
        """(B, N*N*6*24) flat logits (log p(i,j,k) + log p(o|i,j,k) up to a constant); -inf if illegal."""
        out = out if out is not None else self(obs)
        lp = out.orient_logp[:, :, None]  # (2, B, 1, Nj, 6, 24)
        o = torch.where(out.type_match[..., None], lp[1], lp[0])
        return (out.move_logits[..., None] + o).flatten(1)

    def value(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """(B,) state value."""
        return self(obs).value

    @staticmethod
    def log_prob(out: PolicyOutput, actions: torch.Tensor) -> torch.Tensor:
        """(B,) log pi(a | s) of flat actions, without building the flat logits."""
        b, n = out.move_logits.shape[:2]
        i, j, k, o = split_actions(actions, n)
        rows = torch.arange(b, device=actions.device)
        lm = out.move_logits.flatten(1).log_softmax(-1)[rows, actions // NUM_ORIENTATIONS]
        return lm + out.orient_logp[out.type_match[rows, i, j, k].long(), rows, j, k, o]

    @staticmethod
    def entropy(out: PolicyOutput) -> torch.Tensor:
        """(B,) exact entropy H(i,j,k) + E[H(o | i,j,k)] of the factorised policy."""
        pm = out.move_logits.flatten(1).softmax(-1)
        h_o = -(out.orient_logp.exp() * out.orient_logp).sum(-1)[:, :, None]  # (2, B, 1, Nj, 6)
        h_cond = torch.where(out.type_match, h_o[1], h_o[0]).flatten(1)
        return torch.special.entr(pm).sum(-1) + (pm * h_cond).sum(-1)

    @staticmethod
    def select(out: PolicyOutput, deterministic: bool, generator: torch.Generator | None = None) -> torch.Tensor:
        """Actions from a forward pass: the joint mode, or an exact sample of the factorised policy."""
        b, n = out.move_logits.shape[:2]
        rows = torch.arange(b, device=out.move_logits.device)
        best = out.orient_logp.max(-1)  # (2, B, Nj, 6)
        if deterministic:  # argmax over (i,j,k,o) of the joint = argmax of move + best orientation
            joint = out.move_logits + torch.where(out.type_match, best.values[1][:, None], best.values[0][:, None])
            m = joint.flatten(1).argmax(-1)
        else:
            m = torch.multinomial(out.move_logits.flatten(1).softmax(-1), 1, generator=generator).squeeze(1)
        i, j, k = m // (n * FACES), (m // FACES) % n, m % FACES
        c = out.type_match[rows, i, j, k].long()
        if deterministic:
            o = best.indices[c, rows, j, k]
        else:
            o = torch.multinomial(out.orient_logp[c, rows, j, k].exp(), 1, generator=generator).squeeze(1)
        return m * NUM_ORIENTATIONS + o

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor], deterministic: bool = False,
            generator: torch.Generator | None = None) -> torch.Tensor:
        """(B,) long flat actions; always legal."""
        return self.select(self(obs), deterministic, generator)


class Discriminator(nn.Module):
    """GAIL discriminator D(s, a) = P(the pair is the expert's), with the policy's encoder style."""

    def __init__(self, config: NetConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or NetConfig()
        d = config.dim
        self.encoder = RelationalEncoder(config)
        self.orient_emb = nn.Linear(9, d)
        self.head = mlp(6 * d + 12, d, 1)

    def logits(self, obs: Mapping[str, torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
        """(B,) logit of D; use this (with ``softplus``/BCE-with-logits) for numerically stable losses."""
        enc = self.encoder(obs)
        hm, he, cells = enc.modules, enc.entries, enc.cells
        b, n = cells.shape[:2]
        i, j, k, o = split_actions(actions.long(), n)
        rows = torch.arange(b, device=cells.device)
        dvec = self.encoder.dir_vec[self.encoder.rot_faces[enc.orient[rows, j], k]]  # (B, 3)
        dest = cells[rows, j] + dvec
        match = (dest[:, None] == enc.t_cells).all(-1)  # (B, E)
        is_target = match.any(-1)
        req = torch.where(is_target, (match.long() * enc.t_orient).sum(-1), ANY)
        occ = (dest[:, None] == cells).all(-1)  # (B, N)
        flags = torch.stack([is_target, (match & enc.same_type[rows, i]).any(-1), o == req, occ[rows, i],
                             occ.any(-1), is_target & (req == ANY)], -1).float()
        feats = torch.cat([hm[rows, i], hm[rows, j], torch.einsum("be,bed->bd", match.float(), he),
                           self.orient_emb(self.encoder.rot9[o]), hm.mean(1), he.mean(1), dvec.float(),
                           dest.float() / self.config.coord_scale, flags], -1)
        return self.head(feats).squeeze(-1)

    def forward(self, obs: Mapping[str, torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
        """(B,) D(s, a) in (0, 1)."""
        return torch.sigmoid(self.logits(obs, actions))


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


__all__ = ["Discriminator", "NetConfig", "PolicyOutput", "RelationalEncoder", "SequencePolicy", "as_batch",
           "count_parameters", "legal_moves", "split_actions"]
