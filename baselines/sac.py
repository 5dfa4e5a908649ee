"""Discrete SAC (Christodoulou 2019) for ``SpacecraftReconfig-v1``'s masked, factorised action space.

- Actor: a :class:`~maniskill_recon.policies.network.SequencePolicy`, pi(i,j,k,o) = p(i,j,k) p(o|i,j,k),
  illegal moves get probability 0 from the env's ``move_mask``. ``--init`` starts it from an IL
  checkpoint (``baselines/il.py``).
- Twin critics Q1, Q2 and their target copies: SequencePolicy-shaped networks read as a dueling
  Q-function over legal actions, Q(s, (i,j,k,o)) = V(s) + A(s, i,j,k) + O(c, r, o), with V the value
  head, A the (masked) move logits and O the orientation log-table + log 24 (channel c = "the target
  wants i's type at slot (j,k)", r = the orientation that slot requires). Targets follow by soft
  updates theta^- <- (1 - tau) theta^- + tau theta.
- Soft value V(s') = sum_a pi(a|s') (min_c Q_c^-(s', a) - alpha log pi(a|s')). The entropy part is the
  exact factorised entropy (:meth:`SequencePolicy.entropy`, no flat tensor); the elementwise minimum of
  the twin critics does not factorise, so E_pi[min Q] builds a (batch, L, 24) tensor per update on
  the L legal move columns of the batch's states (:class:`Columns`; only they have pi > 0), not on all
  N*N*6. An update still costs six network passes (~0.17 s at 16 modules, batch 64, one CPU thread),
  which is why ``recon bench learning`` runs SAC with 32 envs per update step.
  The actor loss E_s[-alpha H(pi(s)) - E_pi[min Q(s, .)]] uses the same tensor (critic values detached,
  taken from the critic step's forward pass before its optimiser step, saving two forward passes).
- Automatic entropy tuning: per-state target entropy ``target_entropy_scale * log(#legal actions)``
  (the legal count changes from state to state; Christodoulou's 0.98 log|A| would force a nearly
  uniform policy over ~2,000 legal actions and undo an IL init, so the default scale is 0.1).
- Replay: :class:`~maniskill_recon.policies.replay.ReplayBuffer` of (obs, action, reward, next_obs,
  terminated) in the compact ``move_mask`` form (bit-packed). A truncated episode is bootstrapped from
  its last observation (the env's ``final_obs`` plus its recomputed move mask).

Table I defaults: buffer 4.8e5, tau 1e-3, batch 64, gamma 0.99, actor lr 1e-5, critic lr 2e-5. The
tests' tiny runs (``tests/test_sac.py``, ~1.5k env steps on 8 envs) use critic lr 1e-3 (and actor lr
3e-4 when learning from scratch: 10% -> 98% greedy success on depth 1-2 scrambles of example-L4 for
seed 1; seed 2 needs ~3k steps); alpha's own lr (3e-4) and initial value (0.01) are not in Table I.

``--resume`` continues from ``run_dir``'s checkpoints (actor,
critics, targets, alpha, optimisers, step; the replay buffer too with ``--save-buffer``, otherwise a
resumed run refills ``learning_starts`` transitions before updating again). Deterministic for a seed
on CPU.

    python baselines/sac.py --task example-L4 --scramble-max 2 --init runs/il/policy.safetensors
"""

from __future__ import annotations

import copy
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import tyro
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from maniskill_recon.envs.action_layout import FACES
from maniskill_recon.model.files import write_bytes_atomic
from maniskill_recon.model.orientation import NUM_ORIENTATIONS
from maniskill_recon.policies.checkpoint import load_checkpoint, save_checkpoint
from maniskill_recon.policies.curriculum import TrainingDistribution, evaluation_source
from maniskill_recon.policies.expert import ObsBatch
from maniskill_recon.policies.network import NetConfig, PolicyOutput, SequencePolicy, split_actions
from maniskill_recon.policies.replay import ReplayBuffer
from maniskill_recon.policies.rollout import (
    EpisodeTracker,
    evaluate_policy,
    load_init,
    load_optimizer_tensors,
    load_training_state,
    make_env,
    make_source,
    optimizer_tensors,
    save_training_state,
    seed_everything,
    set_torch_threads,
)
from maniskill_recon.policies.run_args import RLArgs, finish_run, tensorboard_writer
from maniskill_recon.policies.training_record import read_record, stage


@dataclass
class Args(RLArgs):
    exp_name: str = "sac"
    num_envs: int = 4
    """batched envs; every batched step adds ``num_envs`` transitions"""
    buffer_size: int = 480_000
    """replay capacity in transitions (Table I: 4.8e5)"""
    batch_size: int = 64
    """replay minibatch (Table I: 64)"""
    tau: float = 1e-3
    """soft target update coefficient (Table I)"""
    actor_lr: float = 1e-5
    """actor Adam learning rate (Table I)"""
    critic_lr: float = 2e-5
    """critics' Adam learning rate (Table I)"""
    alpha_lr: float = 3e-4
    """learning rate of log(alpha) (automatic entropy tuning)"""
    alpha_init: float = 0.01
    """initial entropy coefficient"""
    autotune: bool = True
    """tune alpha towards the target entropy; otherwise alpha stays ``alpha_init``"""
    target_entropy_scale: float = 0.1
    """per-state target entropy = this * log(#legal actions of the state)"""
    learning_starts: int = 2_000
    """transitions in the replay buffer before the first update"""
    gradient_steps: int = 1
    """gradient updates (critics, actor, alpha, soft target update) per batched env step"""
    utd: float = 0.0
    """update-to-data ratio: gradient updates per env transition (e.g. 1/128: one update every 128
    transitions, whatever ``num_envs``); 0 = ``gradient_steps`` per batched step"""
    max_grad_norm: float = 10.0
    """gradient clipping of actor and critics"""
    save_buffer: bool = False
    """also checkpoint the replay buffer (up to ~0.5 GB at 4.8e5 transitions of 16 modules)"""
    steps_per_turn: int = 32
    """with --targets random: batched env steps on one module count before the next one's turn
    (each module count has its own env and its own replay buffer, ``buffer_size`` shared evenly)"""
    log_interval: int = 1_000
    """write training scalars every this many env steps"""


# -- Q-values of the factorised action space -----------------------------------------------------
# the orientation term O is a log-softmax table (uniform = -log 24 at initialisation); + log 24 makes it 0
# there, so fresh critics do not start 3.2 below every return (the value head would have to unlearn it)
ORIENT_OFFSET = math.log(NUM_ORIENTATIONS)


def q_of_actions(out: PolicyOutput, actions: torch.Tensor) -> torch.Tensor:
    """(B,) Q(s, a) = V(s) + A(s, i,j,k) + O(c, r, o) of flat actions, read from a critic's forward."""
    b, n = out.move_logits.shape[:2]
    i, j, k, o = split_actions(actions, n)
    rows = torch.arange(b, device=actions.device)
    move = out.move_logits.flatten(1)[rows, actions // NUM_ORIENTATIONS]
    orient = out.orient_logp[out.type_match[rows, i, j, k].long(), out.req[rows, j, k], o] + ORIENT_OFFSET
    return out.value + move + orient


@dataclass
class Columns:
    """The move columns (i, j, k) a Q table is built on, per state, with each one's orientation row.

    Only legal moves have pi > 0, so the soft value and the actor loss need Q on them alone: building
    the table on the legal columns (padded to the batch's most) instead of all N*N*6 is what makes an
    update affordable at 16 modules.
    """

    idx: torch.Tensor  # (B, L) flat move index (i * N + j) * 6 + k
    valid: torch.Tensor  # (B, L) bool: a legal move (False: padding)
    channel: torch.Tensor  # (B, L) long: i's type matches the slot's target entry
    req: torch.Tensor  # (B, L) long: orientation the slot requires (row of the orientation table)


def columns(out: PolicyOutput, legal_only: bool = True) -> Columns:
    """The legal move columns of every state of a forward pass (or all columns)."""
    b, n = out.move_logits.shape[:2]
    flat = out.mask.flatten(1)
    if legal_only:  # a stable sort puts each state's legal moves first, in index order
        width = int(flat.sum(-1).max())
        idx = torch.argsort((~flat).to(torch.uint8), dim=-1, stable=True)[:, :width]
    else:
        idx = torch.arange(flat.shape[1], device=flat.device).expand(b, -1)
    rows = torch.arange(b, device=flat.device)[:, None]
    return Columns(
        idx,
        flat.gather(1, idx),
        out.type_match.flatten(1).gather(1, idx).long(),
        out.req[rows, (idx // FACES) % n, idx % FACES],
    )


def q_table(out: PolicyOutput, cols: Columns) -> torch.Tensor:
    """(B, L, 24) Q over the columns' (move, orientation) pairs; -inf on illegal moves."""
    move = out.move_logits.flatten(1).gather(1, cols.idx)
    orient = out.orient_logp[cols.channel, cols.req]
    return out.value[:, None, None] + move[..., None] + orient + ORIENT_OFFSET


def expected_q(pi: PolicyOutput, q: torch.Tensor, cols: Columns) -> torch.Tensor:
    """(B,) E_{a ~ pi}[q(a)] of a (B, L, 24) table on ``cols`` (illegal entries, where pi = 0, ignored)."""
    p_move = pi.move_logits.flatten(1).softmax(-1).gather(1, cols.idx)  # (B, L)
    p_orient = pi.orient_logp[cols.channel, cols.req].exp()  # (B, L, 24)
    q = q.masked_fill(~cols.valid[..., None], 0.0)  # 0 * -inf would be NaN
    return (p_move * (p_orient * q).sum(-1)).sum(-1)


def target_entropy(out: PolicyOutput, scale: float) -> torch.Tensor:
    """(B,) ``scale * log(#legal actions)`` per state (legal moves x 24 orientations)."""
    legal = out.mask.flatten(1).sum(-1).clamp(min=1).float() * NUM_ORIENTATIONS
    return scale * legal.log()


def soft_update(target: torch.nn.Module, online: torch.nn.Module, tau: float) -> None:
    """theta^- <- (1 - tau) theta^- + tau theta, in place."""
    with torch.no_grad():
        for t, p in zip(target.parameters(), online.parameters(), strict=True):
            t.lerp_(p, tau)


class SAC:
    """Actor, twin critics, target critics, alpha and their optimisers; one :meth:`update` per batch."""

    def __init__(
        self, args: Args, actor: SequencePolicy, critics: tuple[SequencePolicy, SequencePolicy] | None = None
    ) -> None:
        self.args = args
        self.actor = actor.train()
        self.q1, self.q2 = critics or tuple(SequencePolicy(actor.config).train() for _ in range(2))
        self.q1_target, self.q2_target = copy.deepcopy(self.q1).eval(), copy.deepcopy(self.q2).eval()
        for p in (*self.q1_target.parameters(), *self.q2_target.parameters()):
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=args.actor_lr)
        self.q1_opt = torch.optim.Adam(self.q1.parameters(), lr=args.critic_lr)
        self.q2_opt = torch.optim.Adam(self.q2.parameters(), lr=args.critic_lr)
        self.log_alpha = torch.tensor(float(args.alpha_init)).log().requires_grad_(True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=args.alpha_lr)

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    @torch.no_grad()
    def td_target(self, rewards: torch.Tensor, next_obs: ObsBatch, terminated: torch.Tensor) -> torch.Tensor:
        """r + gamma (1 - terminated) (E_pi[min Q^-(s', .)] + alpha H(pi(s')))."""
        pi = self.actor(next_obs)
        cols = columns(pi)
        q1, q2 = (q_table(q(next_obs), cols) for q in (self.q1_target, self.q2_target))
        q_min = torch.minimum(q1, q2)
        v = expected_q(pi, q_min, cols) + self.alpha * SequencePolicy.entropy(pi)
        return rewards + self.args.gamma * (1.0 - terminated) * v

    def critic_losses(
        self, obs: ObsBatch, actions: torch.Tensor, y: torch.Tensor
    ) -> tuple[torch.Tensor, PolicyOutput, PolicyOutput]:
        o1, o2 = self.q1(obs), self.q2(obs)
        loss = 0.5 * sum((q_of_actions(o, actions) - y).pow(2).mean() for o in (o1, o2))
        return loss, o1, o2

    def update(
        self, batch: tuple[ObsBatch, torch.Tensor, torch.Tensor, ObsBatch, torch.Tensor]
    ) -> dict[str, float]:
        obs, actions, rewards, next_obs, terminated = batch
        a = self.args
        # critics
        y = self.td_target(rewards, next_obs, terminated)
        q_loss, o1, o2 = self.critic_losses(obs, actions, y)
        self.q1_opt.zero_grad()
        self.q2_opt.zero_grad()
        q_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.q1.parameters(), a.max_grad_norm)
        torch.nn.utils.clip_grad_norm_(self.q2.parameters(), a.max_grad_norm)
        self.q1_opt.step()
        self.q2_opt.step()
        # actor: E_s[-alpha H(pi) - E_pi[min Q]]
        cols = columns(o1)
        with torch.no_grad():
            q_min = torch.minimum(q_table(o1, cols), q_table(o2, cols))
        pi = self.actor(obs)
        entropy = SequencePolicy.entropy(pi)
        actor_loss = (-self.alpha * entropy - expected_q(pi, q_min, cols)).mean()
        self.actor_opt.zero_grad()
        actor_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.actor.parameters(), a.max_grad_norm)
        self.actor_opt.step()
        # alpha: raise it when the entropy is below the per-state target
        alpha_loss = torch.zeros(())
        if a.autotune:
            gap = (entropy - target_entropy(pi, a.target_entropy_scale)).detach()
            alpha_loss = (self.log_alpha * gap).mean()
            self.alpha_opt.zero_grad()
            alpha_loss.backward()
            self.alpha_opt.step()
        soft_update(self.q1_target, self.q1, a.tau)
        soft_update(self.q2_target, self.q2, a.tau)
        return {
            "losses/qf_loss": q_loss.item(),
            "losses/actor_loss": actor_loss.item(),
            "losses/alpha_loss": alpha_loss.item(),
            "losses/entropy": entropy.mean().item(),
            "losses/q_mean": q_of_actions(o1, actions).mean().item(),
            "charts/alpha": self.alpha,
        }

    # -- checkpoints -------------------------------------------------------------------------
    def save(self, run_dir: Path, step: int, extra: dict[str, Any]) -> None:
        """Critics, targets and alpha first, the actor (whose sidecar names the step) last."""
        save_training_state(run_dir, self.q1, self.q1_opt, step, name="critic1")
        save_training_state(run_dir, self.q2, self.q2_opt, step, name="critic2")
        save_checkpoint(self.q1_target, run_dir / "critic1_target.safetensors", extra={"step": step})
        save_checkpoint(self.q2_target, run_dir / "critic2_target.safetensors", extra={"step": step})
        alpha = {
            "log_alpha": self.log_alpha.detach().clone()[None],
            **{f"opt.{k}": v for k, v in optimizer_tensors(self.alpha_opt).items()},
        }
        write_bytes_atomic(run_dir / "alpha.safetensors", st_save(alpha, metadata={"step": str(step)}))
        save_training_state(run_dir, self.actor, self.actor_opt, step, extra)

    def load(self, run_dir: Path) -> int:
        load_training_state(run_dir, self.q1, self.q1_opt, name="critic1")
        load_training_state(run_dir, self.q2, self.q2_opt, name="critic2")
        load_training_state(run_dir, self.q1_target, name="critic1_target")
        load_training_state(run_dir, self.q2_target, name="critic2_target")
        alpha = st_load((run_dir / "alpha.safetensors").read_bytes())
        with torch.no_grad():
            self.log_alpha.copy_(alpha["log_alpha"][0])
        load_optimizer_tensors(self.alpha_opt, {k[4:]: v for k, v in alpha.items() if k.startswith("opt.")})
        return load_training_state(run_dir, self.actor, self.actor_opt)


def real_next_obs(env: Any, next_obs: ObsBatch, done: torch.Tensor, info: dict[str, Any]) -> ObsBatch:
    """The observation each transition ended in: for a finished env, its last one (``final_obs`` of the
    env, with the move mask recomputed), not the first of its next episode."""
    if not done.any():
        return next_obs
    final = {k: v.clone() for k, v in next_obs.items()}
    for k, v in info["final_obs"].items():
        final[k][done] = v[done]
    mask = env.k.move_mask(info["final_obs"]["cells"][done], info["final_obs"]["orientations"][done])
    final["move_mask"][done] = mask.flatten(1)
    return final


def updates_per_transition(args: Args) -> float:
    """The run's update-to-data ratio: ``--utd``, or ``gradient_steps`` per ``num_envs`` transitions."""
    return args.utd if args.utd > 0 else args.gradient_steps / args.num_envs


@dataclass
class Lane:
    """One module count's env, the observation to go on from, its replay buffer and episode stats:
    an update samples one buffer, so every batch holds one module count."""

    env: Any
    obs: ObsBatch
    rb: ReplayBuffer
    tracker: EpisodeTracker

    def buffer_path(self, run_dir: Path, single: bool) -> Path:
        return run_dir / ("replay.safetensors" if single else f"replay_n{self.rb.n}.safetensors")


def main(args: Args) -> dict[str, Any]:
    set_torch_threads(args.torch_threads)
    seed_everything(args.seed)
    run_dir = Path(args.run_dir or Path("runs") / args.exp_name)
    if args.targets not in ("task", "random"):
        raise SystemExit(f"--targets must be 'task' or 'random' (got {args.targets!r})")
    if args.steps_per_turn < 1:
        raise SystemExit(f"--steps-per-turn must be at least 1 (got {args.steps_per_turn})")
    single = args.targets == "task"
    source = (
        make_source(args.task, args.scramble_min, args.scramble_max) if single else evaluation_source(args)
    )
    base_record = read_record(args.init)
    if args.resume:
        actor = load_checkpoint(run_dir / "policy.safetensors")[0].train()
        base_record = read_record(run_dir / "policy.safetensors")[:-1]
    else:
        actor = load_init(args.init) if args.init else SequencePolicy(NetConfig(dim=args.dim)).train()
    sac = SAC(args, actor)
    rates = {"actor_lr": args.actor_lr, "critic_lr": args.critic_lr, "alpha_lr": args.alpha_lr}
    step = sac.load(run_dir) if args.resume else 0
    start_step = step
    # a resumed run draws fresh episodes and samples (seeded by the step), still deterministic
    run_seed = args.seed + step
    dist = None
    if single:
        rb = ReplayBuffer(args.buffer_size, source.num_modules)
        env = make_env(source, args.num_envs, run_seed, args.max_episode_steps)
        lanes = [Lane(env, env.reset(seed=run_seed)[0], rb, EpisodeTracker(args.num_envs))]
    else:  # one env per module count (TrainingDistribution: random targets, refreshed, curriculum)
        dist = TrainingDistribution(args, args.num_envs, run_seed, args.max_episode_steps)
        capacity = max(args.batch_size, args.buffer_size // len(dist.sizes))
        lanes = [
            Lane(st.env, st.obs, ReplayBuffer(capacity, n), EpisodeTracker(args.num_envs))
            for n, st in zip(dist.sizes, dist.streams, strict=True)
        ]
    for lane in lanes if args.resume else []:
        if lane.buffer_path(run_dir, single).exists():
            lane.rb.load(lane.buffer_path(run_dir, single))
    gen = torch.Generator().manual_seed(run_seed)

    writer = tensorboard_writer(args, run_dir)
    from tqdm import tqdm

    pbar = tqdm(total=args.total_steps, initial=step, disable=not args.progress, desc="sac")
    history: list[dict[str, float]] = []

    def evaluate_and_save() -> dict[str, float]:
        result = evaluate_policy(sac.actor, source, args.eval_episodes, max_steps=args.max_episode_steps)
        result["step"] = step
        history.append(result)
        if writer:
            for k, v in result.items():
                writer.add_scalar(f"eval/{k}", v, step)
        for lane in lanes if args.save_buffer else []:
            lane.rb.save(lane.buffer_path(run_dir, single))
        record = [*base_record, stage("sac", args, step, rates, args.init, utd=updates_per_transition(args))]
        extra = {"algo": "sac", "task": args.task, "eval": result, "alpha": sac.alpha, "training": record}
        sac.save(run_dir, step, extra)
        pbar.set_postfix(success=f"{result['success_rate']:.2f}")
        return result

    if step == 0:  # the starting point of the learning curve (the IL policy's level with --init)
        evaluate_and_save()
    t0 = time.time()
    updates, credit = 0, 0.0
    stats: dict[str, float] = {}
    next_eval = (step // args.eval_interval + 1) * args.eval_interval
    next_log = (step // args.log_interval + 1) * args.log_interval
    lane, stream, turn_left = lanes[0], None, 0
    while step < args.total_steps:
        if dist is not None and turn_left == 0:  # the next module count's turn
            k = dist.turn % len(dist.streams)
            stream = dist.next(step / args.total_steps)
            lane, turn_left = lanes[k], args.steps_per_turn
            if stream.env is not lane.env:  # new targets (a refresh): the buffer keeps its transitions
                lane.env, lane.obs = stream.env, stream.obs
        actions = sac.actor.act(lane.obs, False, gen)
        next_obs, reward, terminated, truncated, info = lane.env.step(actions)
        done = terminated | truncated
        lane.rb.add(lane.obs, actions, reward, real_next_obs(lane.env, next_obs, done, info), terminated)
        lane.tracker.update(reward, done, terminated)
        lane.obs = next_obs
        if stream is not None:
            stream.obs, turn_left = next_obs, turn_left - 1
        step += args.num_envs
        pbar.update(args.num_envs)
        if len(lane.rb) >= max(args.learning_starts, args.batch_size):
            credit += args.num_envs * updates_per_transition(args)
            while credit >= 1.0 - 1e-9:
                stats = sac.update(lane.rb.sample(args.batch_size, gen))
                updates += 1
                credit -= 1.0
        if step >= next_log:
            next_log = (step // args.log_interval + 1) * args.log_interval
            episodes = [ep for ln in lanes for ep in ln.tracker.pop()]
            if writer:
                sps = (step - start_step) / max(time.time() - t0, 1e-9)
                for k, v in {**stats, "charts/SPS": sps}.items():
                    writer.add_scalar(k, v, step)
            for ep in episodes if writer else []:
                writer.add_scalar("charts/episodic_return", ep["return"], step)
                writer.add_scalar("charts/episodic_length", ep["length"], step)
                writer.add_scalar("charts/success", ep["success"], step)
        if step >= next_eval:
            next_eval = (step // args.eval_interval + 1) * args.eval_interval
            evaluate_and_save()
    wall = time.time() - t0
    final = history[-1] if history and history[-1]["step"] == step else evaluate_and_save()
    return finish_run(
        "sac", run_dir, start_step, step, final, history, wall, pbar, writer,
        updates=updates, alpha=sac.alpha, last_losses=stats,
    )  # fmt: skip


if __name__ == "__main__":
    summary = main(tyro.cli(Args))
    print({k: v for k, v in summary.items() if k != "history"}, file=sys.stderr)
