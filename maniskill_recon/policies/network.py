"""Goal-conditioned, masked policy/value network and GAIL discriminator for ``SpacecraftReconfig-v1``.

In the spirit of the paper's Fig. 7 (state + target in, masked softmax over moves out), but relational,
so one set of weights serves any module count and any type names:

- Types enter only as equality tests (module vs target entry, module vs module), never as an index:
  renaming every type of a task leaves every input, hence every output, unchanged.
- Geometry is anchor-relative (as in the observation); orientations enter as rotation matrices.
- Modules and target entries are embedded per element and mixed by attention whose logits and
  messages see pairwise features (relative position, distance, same type, adjacency/coincidence).
- Move (i, j, k, o) docks module i next to j across j's local face k. The destination cell is computed
  exactly (lattice arithmetic need not be learned) and embedded as a "slot" s_jk; then
  logit(i, j, k) = <q_c(h_i), k_c(s_jk)>, with channel c = "the target wants i's type at this slot".
- Orientation: no move's reachability depends on any module's orientation; orientation only decides
  whether an entry is satisfied. So p(o | i, j, k) is learned as a function of c and of the slot's
  required orientation (or none): a (2, 25, 24) table. The policy factorises exactly, p(i,j,k) p(o|i,j,k);
  sampling, log-probabilities and entropies never build the (B, N*N*6*24) tensor (only
  :meth:`SequencePolicy.policy_logits` does, for APIs that want flat logits).

Illegal moves get -inf; legality comes from ``move_mask`` (B, N*N*6) or ``action_mask`` (B, A).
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

OBS_KEYS = (
    "cells",
    "orientations",
    "types",
    "target_cells",
    "target_types",
    "target_orientations",
    "satisfied",
    "action_mask",
    "move_mask",
)
ANY = NUM_ORIENTATIONS  # target_orientations value meaning "any orientation"; also "slot is no target"
_PAIR = 3  # pairwise scalars per edge: L1 distance, same type, adjacent (modules) / coincident (entries)
Obs = Mapping[str, torch.Tensor]


@dataclass(frozen=True)
class NetConfig:
    """Architecture hyper-parameters (saved in the checkpoint sidecar)."""

    dim: int = 32
    heads: int = 2
    layers: int = 2
    coord_scale: float = 4.0  # cells are divided by this; a scale, not a size limit


def as_batch(
    obs: Mapping[str, Any] | Sequence[Mapping[str, Any]], device: torch.device | str | None = None
) -> dict[str, torch.Tensor]:
    """Batched tensors from one env observation (numpy, unbatched), a list of them, or a batched dict."""
    if isinstance(obs, Sequence):
        keys = [k for k in OBS_KEYS if k in obs[0]]
        return {k: torch.stack([torch.as_tensor(np.asarray(o[k])) for o in obs]).to(device) for k in keys}
    batched = len(obs["cells"].shape) == 3
    tensors = {k: torch.as_tensor(obs[k], device=device) for k in OBS_KEYS if k in obs}
    return tensors if batched else {k: v.unsqueeze(0) for k, v in tensors.items()}


def legal_moves(obs: Obs) -> torch.Tensor:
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


def cell_key(cells: torch.Tensor) -> torch.Tensor:
    """(..., 3) long cells -> (...) one integer each, so cell equality is one comparison, not three."""
    c = cells + (1 << 19)  # coordinates stay far inside +-2^19; 3 x 20 bits fit in int64
    return (c[..., 0] << 40) | (c[..., 1] << 20) | c[..., 2]


def gumbel_argmax(logits: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """A sample of softmax(logits) along the last axis (Gumbel-max: much faster than multinomial here)."""
    # Exp(1) noise, kept off 0 so that -inf (illegal) logits stay -inf instead of becoming NaN
    noise = torch.empty_like(logits).exponential_(generator=generator).clamp_(min=1e-30).log_()
    return (logits - noise).argmax(-1)


def mlp(i: int, h: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, h), nn.ReLU(), nn.Linear(h, o))


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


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


class Pairs(NamedTuple):
    """Edge features of queries against keys, kept factored: node positions (relative positions are
    their differences) and the pairwise scalars (B, 3, Q, K)."""

    pos_q: torch.Tensor
    pos_k: torch.Tensor
    scal: torch.Tensor


class RelationalAttention(nn.Module):
    """Multi-head attention over one or more key sets (each with its own key/value projection), with a
    per-head logit bias from the pairwise scalars and a message that also carries the attention-weighted
    relative position and scalars. (A linear bias on relative position would cancel in the softmax.)"""

    def __init__(self, dim: int, heads: int, key_sets: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.ModuleList(nn.Linear(dim, 2 * dim) for _ in range(key_sets))
        self.pair_bias = nn.Parameter(torch.zeros(heads, _PAIR))
        self.edge_out = nn.Linear(heads * (3 + _PAIR), dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, ctxs: Sequence[torch.Tensor], pairs: Pairs) -> torch.Tensor:
        b, nq, d = x.shape
        h, dh = self.heads, d // self.heads
        kv = torch.cat([lin(c) for lin, c in zip(self.kv, ctxs, strict=True)], 1)
        nk = kv.shape[1]
        q = self.q(x).view(b, nq, h, dh).transpose(1, 2)
        k, v = kv.view(b, nk, 2, h, dh).permute(2, 0, 3, 1, 4)
        v = torch.cat([v, pairs.pos_k[:, None].expand(-1, h, -1, -1)], -1)  # positions ride with values
        bias = torch.einsum("hf,bfqk->bhqk", self.pair_bias, pairs.scal)
        att = (q @ k.transpose(-1, -2) / math.sqrt(dh) + bias).softmax(-1)  # (B, H, Q, K)
        mv = att @ v
        msg = mv[..., :dh].transpose(1, 2).reshape(b, nq, d)
        rel = mv[..., dh:] - pairs.pos_q[:, None]  # weights sum to 1: mean relative position
        sc = (att[:, :, None] * pairs.scal[:, None]).sum(-1).transpose(-1, -2)  # (B, H, Q, 3)
        return self.out(msg) + self.edge_out(torch.cat([rel, sc], -1).transpose(1, 2).reshape(b, nq, -1))


class Block(nn.Module):
    """Modules attend to modules and target entries at once; entries attend to modules (pre-LN residual)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.ln_m, self.ln_e = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.att_m = RelationalAttention(dim, heads, key_sets=2)
        self.att_e = RelationalAttention(dim, heads, key_sets=1)
        self.ff_m = nn.Sequential(nn.LayerNorm(dim), mlp(dim, 2 * dim, dim))
        self.ff_e = nn.Sequential(nn.LayerNorm(dim), mlp(dim, 2 * dim, dim))

    def forward(
        self, hm: torch.Tensor, he: torch.Tensor, pairs: tuple[Pairs, Pairs]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        m, e = self.ln_m(hm), self.ln_e(he)
        hm = hm + self.att_m(m, (m, e), pairs[0])
        he = he + self.att_e(e, (m,), pairs[1])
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

    def forward(self, obs: Obs) -> Encoded:
        s = self.config.coord_scale
        cells, t_cells = obs["cells"].long(), obs["target_cells"].long()
        orient, t_orient = obs["orientations"].long(), obs["target_orientations"].long()
        types, t_types = obs["types"].long(), obs["target_types"].long()
        sat = obs["satisfied"].bool()
        b, n = orient.shape
        at = cell_key(cells)[:, :, None] == cell_key(t_cells)[:, None]  # (B, N, E) module n sits on entry e
        same = types[:, :, None] == t_types[:, None]  # (B, N, E): the only way entry types are seen
        anchor = torch.zeros(b, n, 1, device=cells.device)
        anchor[:, 0] = 1.0
        f = torch.Tensor.float
        xm = torch.cat(
            [
                f(cells) / s,
                self.rot9[orient],
                anchor,
                f((at & sat[:, None]).any(-1, keepdim=True)),
                f(at.any(-1, keepdim=True)),
                f((at & same).any(-1, keepdim=True)),
            ],
            -1,
        )
        xe = torch.cat(
            [
                f(t_cells) / s,
                self.rot9[t_orient],
                f(t_orient == ANY)[..., None],
                f(sat)[..., None],
                f(at.any(1))[..., None],
                f((at & same).any(1))[..., None],
            ],
            -1,
        )
        pm, pe = f(cells) / s, f(t_cells) / s
        d_mm = (cells[:, :, None] - cells[:, None]).abs().sum(-1)
        d_me = (cells[:, :, None] - t_cells[:, None]).abs().sum(-1)
        scal_mm = torch.stack([f(d_mm) / s, f(types[:, :, None] == types[:, None]), f(d_mm == 1)], 1)
        scal_me = torch.stack([f(d_me) / s, f(same), f(at)], 1)  # (B, 3, N, E)
        pairs = (
            Pairs(pm, torch.cat([pm, pe], 1), torch.cat([scal_mm, scal_me], 3)),
            Pairs(pe, pm, scal_me.transpose(2, 3)),
        )
        hm, he = self.embed_m(xm), self.embed_e(xe)
        for block in self.blocks:
            hm, he = block(hm, he, pairs)
        return Encoded(hm, he, cells, orient, t_cells, t_orient, same, f(sat))


class PolicyOutput(NamedTuple):
    """The factorised policy: p(i, j, k) = softmax(``move_logits``); p(o | i, j, k) =
    exp(``orient_logp[c, req[j, k]]``) with channel c = ``type_match[i, j, k]``."""

    move_logits: torch.Tensor  # (B, N, N, 6), -inf where illegal
    type_match: torch.Tensor  # (B, N, N, 6) bool: the target wants i's type in slot (j, k)
    req: torch.Tensor  # (B, N, 6) long: orientation the slot's entry requires, ANY if none/free
    orient_logp: torch.Tensor  # (2, 25, 24) log p(o | channel, required orientation)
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
        # slot (j, k) embedding: one hidden layer whose input projections are applied to the small
        # per-module / per-entry tensors before broadcasting, so no wide concatenation is built per slot
        self.slot_h = nn.Linear(d, d)
        self.slot_e = nn.Linear(d, d, bias=False)
        self.slot_f = nn.Linear(8, d, bias=False)
        # bilinear move scores, two channels: the target wants i's type at the slot (1) or not (0)
        self.query = nn.ModuleList(nn.Linear(d, d) for _ in range(2))
        self.key = nn.ModuleList(nn.Linear(d, d) for _ in range(2))
        self.flag_bias = nn.Parameter(torch.zeros(2))  # logit bonus for (type match, in-place move)
        self.orient_bias = nn.Parameter(torch.zeros(2, NUM_ORIENTATIONS))
        self.orient_match = nn.Parameter(torch.zeros(2))  # bonus for the required orientation, per channel
        eye = torch.eye(NUM_ORIENTATIONS + 1, NUM_ORIENTATIONS)  # row ANY: nothing required
        self.register_buffer("req_onehot", eye, persistent=False)
        self.value_head = mlp(2 * d + 1, d, 1)

    def orientation_table(self) -> torch.Tensor:
        """(2, 25, 24) log p(o | channel, required orientation); row 24 = nothing required."""
        logits = self.orient_bias[:, None] + self.orient_match[:, None, None] * self.req_onehot
        return logits.log_softmax(-1)

    def forward(self, obs: Obs) -> PolicyOutput:
        enc = self.encoder(obs)
        hm, he, cells = enc.modules, enc.entries, enc.cells
        b, n, d = hm.shape
        dvec = self.encoder.dir_vec[self.encoder.rot_faces[enc.orient]]  # (B, N, 6, 3) world step of face k
        dest = cells[:, :, None] + dvec
        match = cell_key(dest)[..., None] == cell_key(enc.t_cells)[:, None, None]  # (B, Nj, 6, E)
        occ = cell_key(dest)[..., None] == cell_key(cells)[:, None, None]  # (B, Nj, 6, Ni)
        matchf = match.float()
        is_target = match.any(-1)
        flags = torch.cat(
            [
                dvec.float(),
                dest.float() / self.config.coord_scale,
                is_target[..., None].float(),
                occ.any(-1, keepdim=True).float(),
            ],
            -1,
        )
        entry_at = torch.einsum("bjke,bed->bjkd", matchf, self.slot_e(he))
        hidden = torch.relu(self.slot_h(hm)[:, :, None] + entry_at + self.slot_f(flags))  # (B, Nj, 6, D)
        tm = torch.einsum("bie,bjke->bijk", enc.same_type.float(), matchf) > 0.5
        in_place = occ.permute(0, 3, 1, 2)  # (B, Ni, Nj, 6): the slot is i's own cell (a re-orientation)
        s0, s1 = (
            torch.bmm(self.query[c](hm), self.key[c](hidden).view(b, n * FACES, d).transpose(1, 2)).view(
                b, n, n, FACES
            )
            for c in range(2)
        )
        move = torch.where(tm, s1, s0) / math.sqrt(d) + self.flag_bias[0] * tm + self.flag_bias[1] * in_place
        mask = legal_moves(obs)
        # a state with no legal move at all (only N = 1) would give NaNs; fall back to uniform there
        mask = mask | ~mask.flatten(1).any(1)[:, None, None, None]
        move = move.masked_fill(~mask, float("-inf"))
        req = torch.where(is_target, (match.long() * enc.t_orient[:, None, None]).sum(-1), ANY)
        pooled = torch.cat([hm.mean(1), he.mean(1), enc.satisfied.mean(1, keepdim=True)], -1)
        value = self.value_head(pooled).squeeze(-1)
        return PolicyOutput(move, tm, req, self.orientation_table(), dest, mask, value)

    # -- the policy API ----------------------------------------------------------------------
    def policy_logits(self, obs: Obs, out: PolicyOutput | None = None) -> torch.Tensor:
        """(B, N*N*6*24) flat logits (log p(i,j,k) + log p(o|i,j,k) up to a constant); -inf if illegal."""
        out = out if out is not None else self(obs)
        lp = out.orient_logp[:, out.req][:, :, None]  # (2, B, 1, Nj, 6, 24)
        return (out.move_logits[..., None] + torch.where(out.type_match[..., None], lp[1], lp[0])).flatten(1)

    def value(self, obs: Obs) -> torch.Tensor:
        """(B,) state value."""
        return self(obs).value

    @staticmethod
    def log_prob(out: PolicyOutput, actions: torch.Tensor) -> torch.Tensor:
        """(B,) log pi(a | s) of flat actions, without building the flat logits."""
        b, n = out.move_logits.shape[:2]
        i, j, k, o = split_actions(actions, n)
        rows = torch.arange(b, device=actions.device)
        lm = out.move_logits.flatten(1).log_softmax(-1)[rows, actions // NUM_ORIENTATIONS]
        return lm + out.orient_logp[out.type_match[rows, i, j, k].long(), out.req[rows, j, k], o]

    @staticmethod
    def entropy(out: PolicyOutput) -> torch.Tensor:
        """(B,) exact entropy H(i,j,k) + E[H(o | i,j,k)] of the factorised policy."""
        logp = out.move_logits.flatten(1).log_softmax(-1)
        pm = logp.exp()
        # zero the -inf of illegal moves before multiplying: 0 * -inf would make the gradient NaN
        h_move = -(pm * logp.masked_fill(~out.mask.flatten(1), 0.0)).sum(-1)
        h_o = -(out.orient_logp.exp() * out.orient_logp).sum(-1)[:, out.req][:, :, None]  # (2, B, 1, Nj, 6)
        h_cond = torch.where(out.type_match, h_o[1], h_o[0]).flatten(1)
        return h_move + (pm * h_cond).sum(-1)

    @staticmethod
    def select(
        out: PolicyOutput, deterministic: bool, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Actions from a forward pass: the joint mode, or an exact sample of the factorised policy."""
        b, n = out.move_logits.shape[:2]
        rows = torch.arange(b, device=out.move_logits.device)
        best = out.orient_logp.max(-1)  # (2, 25)
        if deterministic:  # argmax over (i,j,k,o) of the joint = argmax of move + best orientation
            bv = best.values[:, out.req][:, :, None]  # (2, B, 1, Nj, 6)
            m = (out.move_logits + torch.where(out.type_match, bv[1], bv[0])).flatten(1).argmax(-1)
        else:
            m = gumbel_argmax(out.move_logits.flatten(1), generator)
        i, j, k = m // (n * FACES), (m // FACES) % n, m % FACES
        c, r = out.type_match[rows, i, j, k].long(), out.req[rows, j, k]
        o = best.indices[c, r] if deterministic else gumbel_argmax(out.orient_logp[c, r], generator)
        return m * NUM_ORIENTATIONS + o

    @torch.no_grad()
    def act(
        self, obs: Obs, deterministic: bool = False, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """(B,) long flat actions; always legal (where any legal action exists)."""
        return self.select(self(obs), deterministic, generator)


class Discriminator(nn.Module):
    """GAIL discriminator D(s, a) = P(the pair is the expert's), with the policy's encoder style."""

    def __init__(self, config: NetConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or NetConfig()
        d = config.dim
        self.encoder = RelationalEncoder(config)
        self.orient_emb = nn.Linear(9, d)  # the chosen orientation, as a rotation matrix
        self.head = mlp(6 * d + 12, 2 * d, 1)

    def logits(self, obs: Obs, actions: torch.Tensor) -> torch.Tensor:
        """(B,) logit of D; use this (BCE-with-logits, ``softplus``) for numerically stable losses."""
        enc = self.encoder(obs)
        hm, he, cells = enc.modules, enc.entries, enc.cells
        b, n = cells.shape[:2]
        i, j, k, o = split_actions(actions.long(), n)
        rows = torch.arange(b, device=cells.device)
        dvec = self.encoder.dir_vec[self.encoder.rot_faces[enc.orient[rows, j], k]]  # (B, 3)
        dest = cells[rows, j] + dvec
        match = cell_key(dest)[:, None] == cell_key(enc.t_cells)  # (B, E)
        is_target = match.any(-1)
        req = torch.where(is_target, (match.long() * enc.t_orient).sum(-1), ANY)
        occ = cell_key(dest)[:, None] == cell_key(cells)  # (B, N)
        flags = torch.stack(
            [
                is_target,
                (match & enc.same_type[rows, i]).any(-1),
                o == req,
                occ[rows, i],
                occ.any(-1),
                is_target & (req == ANY),
            ],
            -1,
        ).float()
        feats = torch.cat(
            [
                hm[rows, i],
                hm[rows, j],
                torch.einsum("be,bed->bd", match.float(), he),
                self.orient_emb(self.encoder.rot9[o]),
                hm.mean(1),
                he.mean(1),
                dvec.float(),
                dest.float() / self.config.coord_scale,
                flags,
            ],
            -1,
        )
        return self.head(feats).squeeze(-1)

    def forward(self, obs: Obs, actions: torch.Tensor) -> torch.Tensor:
        """(B,) D(s, a) in (0, 1)."""
        return torch.sigmoid(self.logits(obs, actions))
