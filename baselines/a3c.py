"""IL+A3C for ``SpacecraftReconfig-v1``: the paper's Algorithm 1 (Sec. IV.A, Table I), one readable script.

Global parameters theta (policy and value share the relational encoder of
:class:`~maniskill_recon.policies.network.SequencePolicy`) live in shared memory (``share_memory()``),
with a shared Adam state. Each worker process owns a natively batched env
(:class:`~maniskill_recon.envs.batched.BatchedSpacecraftReconfigEnv`) and a local copy theta'. A
worker repeatedly: synchronises theta' <- theta, runs ``t_max`` (24) masked steps, computes the n-step
returns ``R = r_i + gamma R`` bootstrapped from the *target network* theta^- (Alg. 1), accumulates the
policy-gradient (advantage R - V(s_i)), value and entropy-bonus gradients, and applies them to theta
asynchronously (Hogwild, no lock). theta^- <- theta every ``target_interval`` global env steps.

Options: ``--init`` starts from a BC or GAIL checkpoint (``baselines/il.py``, ``baselines/gail.py``:
from the latter this is the paper's ``bc+gail+a3c``); ``--gail`` adds the reward ``-log(1 - D(s, a))``
of a discriminator (``--disc``, e.g. ``gail.py``'s ``discriminator.safetensors``); ``--targets random``
trains goal-conditioned on random targets (:mod:`maniskill_recon.policies.curriculum`);
``--num-workers 0`` runs one worker in the main process (synchronous, bit-for-bit deterministic for a
seed on CPU; with >= 1 worker processes the interleaving of asynchronous updates is not
deterministic); ``--ray-address`` runs the workers as Ray actors that return gradients to the driver,
which owns theta (Ray is optional: ``pip install ray``).

    python baselines/a3c.py --task example-L4 --scramble-max 2 --init runs/il/policy.safetensors
    tensorboard --logdir runs
"""

from __future__ import annotations

import copy
import os
import queue as queue_mod
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
import torch.multiprocessing as mp
import tyro

from maniskill_recon.policies.actor_critic import actor_critic_loss, param_groups
from maniskill_recon.policies.curriculum import TrainingDistribution, evaluation_source
from maniskill_recon.policies.network import NetConfig, SequencePolicy
from maniskill_recon.policies.rollout import (
    EpisodeTracker,
    collect_rollout,
    evaluate_policy,
    gail_reward_fn,
    load_discriminator,
    load_init,
    load_training_state,
    nstep_returns,
    save_training_state,
    seed_everything,
    set_torch_threads,
    write_json,
)
from maniskill_recon.policies.run_args import GailRLArgs, tensorboard_writer
from maniskill_recon.policies.training_record import read_record, stage


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@dataclass
class Args(GailRLArgs):
    exp_name: str = "a3c"
    num_workers: int = available_cpus()
    """asynchronous workers (the paper: 32 threads); 0 = one worker inside the main process"""
    envs_per_worker: int = 8
    """batched envs stepped together by each worker"""
    t_max: int = 24
    """rollout length per update (Table I, 'footsteps')"""
    actor_lr: float = 1e-5
    """learning rate of all non-value parameters (Table I)"""
    critic_lr: float = 2e-5
    """learning rate of the value head (Table I)"""
    entropy_coef: float = 0.01
    """entropy bonus weight"""
    value_coef: float = 0.5
    """value loss weight"""
    max_grad_norm: float = 1.0
    """gradient clipping of each worker's update"""
    target_interval: int = 4800
    """I_target: copy theta -> theta^- every this many global env steps"""
    ray_address: str | None = None
    """run workers as Ray actors on this cluster ('local' starts one here); needs Ray installed"""
    start_method: str = "spawn"
    """torch.multiprocessing start method of the worker processes"""


# -- optimiser with shared state ----------------------------------------------------------------
class SharedAdam(torch.optim.Adam):
    """Adam whose moments and step counters live in shared memory, so every worker updates one state.

    ``shared_state`` (one (step, exp_avg, exp_avg_sq) triple per parameter) is what the main process
    hands the workers; a worker builds its own SharedAdam over the shared parameters with it.
    """

    def __init__(
        self, params: Any, shared_state: list[tuple[torch.Tensor, ...]] | None = None, **kwargs: Any
    ) -> None:
        super().__init__(params, foreach=False, **kwargs)
        plist = [p for g in self.param_groups for p in g["params"]]
        if shared_state is None:
            shared_state = [
                (
                    torch.zeros(()).share_memory_(),
                    torch.zeros_like(p).share_memory_(),
                    torch.zeros_like(p).share_memory_(),
                )
                for p in plist
            ]
        self.shared_state = shared_state
        for p, (step, m, v) in zip(plist, shared_state, strict=True):
            self.state[p] = {"step": step, "exp_avg": m, "exp_avg_sq": v}


def disc_path(args: Args) -> str:
    if args.disc:
        return args.disc
    if not args.init:
        raise SystemExit(
            "--gail needs --disc, or an --init checkpoint with discriminator.safetensors beside it"
        )
    return str(Path(args.init).with_name("discriminator.safetensors"))


# -- one worker ----------------------------------------------------------------------------------
class Worker:
    """A worker's env, local network theta' and sampler; :meth:`gradients` is one Alg. 1 iteration."""

    def __init__(self, args: Args, rank: int, config: NetConfig, start_step: int = 0) -> None:
        set_torch_threads(args.torch_threads)
        self.args, self.rank = args, rank
        seed = args.seed + 1009 * (rank + 1) + start_step  # a resumed run draws fresh episodes
        torch.manual_seed(seed)
        self.dist = TrainingDistribution(args, args.envs_per_worker, seed, args.max_episode_steps)
        self.local = SequencePolicy(config).train()
        self.gen = torch.Generator().manual_seed(seed)
        self.trackers = [EpisodeTracker(args.envs_per_worker) for _ in self.dist.streams]
        self.reward_fn = None
        if args.gail:
            self.reward_fn = gail_reward_fn(load_discriminator(disc_path(args)), args.gail_coef)

    def gradients(
        self, weights: dict[str, torch.Tensor], target: SequencePolicy, progress: float = 1.0
    ) -> tuple[list[torch.Tensor | None], dict[str, Any]]:
        """Sync theta' <- theta, roll out t_max steps on the next training stream (``progress`` of the
        budget sets the curriculum's depth), return d theta' (not applied) and stats."""
        a = self.args
        self.local.load_state_dict(weights)
        k = self.dist.turn % len(self.dist.streams)
        stream = self.dist.next(progress)
        ro = collect_rollout(
            self.local,
            stream.env,
            stream.obs,
            a.t_max,
            a.gamma,
            self.gen,
            value_net=target,
            reward_fn=self.reward_fn,
            tracker=self.trackers[k],
        )
        stream.obs = ro.last_obs
        with torch.no_grad():
            bootstrap = target(ro.last_obs).value  # R = V(s_t; theta^-) for a non-terminal s_t
        returns = nstep_returns(ro.rewards, ro.dones, bootstrap, a.gamma).flatten()
        loss, parts = actor_critic_loss(
            self.local, ro.obs, ro.actions.flatten(), returns, a.value_coef, a.entropy_coef
        )
        self.local.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.local.parameters(), a.max_grad_norm)
        grads = [None if p.grad is None else p.grad.clone() for p in self.local.parameters()]
        stats = {
            "rank": self.rank,
            "steps": a.t_max * a.envs_per_worker,
            **parts,
            "grad_norm": float(grad_norm),
            "episodes": ro.episodes,
        }
        return grads, stats


def apply_gradients(
    shared: SequencePolicy, opt: torch.optim.Optimizer, grads: list[torch.Tensor | None]
) -> None:
    """The asynchronous update of theta with d theta' (Hogwild: no lock around the step)."""
    for p, g in zip(shared.parameters(), grads, strict=True):
        p.grad = g
    opt.step()
    opt.zero_grad(set_to_none=True)


def count_steps(
    counter: Any, lock: Any, steps: int, interval: int, shared: SequencePolicy, target: SequencePolicy
) -> int:
    """T += steps; theta^- <- theta when T crosses a multiple of I_target. Returns the new T."""
    with lock:
        before = counter.value
        counter.value = after = before + steps
        if before // interval != after // interval:
            target.load_state_dict(shared.state_dict())
    return after


def worker_process(
    rank: int,
    args: Args,
    shared: SequencePolicy,
    target: SequencePolicy,
    shared_state: list[tuple[torch.Tensor, ...]],
    counter: Any,
    lock: Any,
    updates: Any,
    out_queue: Any,
    start_step: int,
) -> None:
    """Entry point of a worker process (Alg. 1's thread)."""
    worker = Worker(args, rank, shared.config, start_step)
    opt = SharedAdam(param_groups(shared, args.actor_lr, args.critic_lr), shared_state)
    while counter.value < args.total_steps:
        grads, stats = worker.gradients(shared.state_dict(), target, counter.value / args.total_steps)
        apply_gradients(shared, opt, grads)
        updates[rank] += 1
        stats["T"] = count_steps(counter, lock, stats["steps"], args.target_interval, shared, target)
        out_queue.put(stats)
    out_queue.put({"rank": rank, "finished": True})


# -- Ray backend (optional) ----------------------------------------------------------------------
class RayWorker:
    """Ray actor around :class:`Worker`: receives theta and theta^-, returns gradients."""

    def __init__(self, args: Args, rank: int, config: dict[str, Any], start_step: int) -> None:
        self.worker = Worker(args, rank, NetConfig(**config), start_step)
        self.target = SequencePolicy(NetConfig(**config)).eval()

    def gradients(
        self,
        weights: dict[str, torch.Tensor],
        target_weights: dict[str, torch.Tensor] | None,
        progress: float = 1.0,
    ) -> tuple[list[torch.Tensor | None], dict[str, Any]]:
        if target_weights is not None:
            self.target.load_state_dict(target_weights)
        return self.worker.gradients(weights, self.target, progress)


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise SystemExit(
            "--ray-address needs Ray, which is not installed: pip install 'ray>=2.9' "
            "(or pip install -e '.[distributed]'); without it, leave --ray-address out "
            "to run the workers as local processes"
        ) from None
    return ray


# -- the training loop ---------------------------------------------------------------------------
def main(args: Args) -> dict[str, Any]:
    if args.ray_address:
        import_ray()  # fail before any set-up when Ray is missing
    set_torch_threads(args.torch_threads)
    seed_everything(args.seed)
    run_dir = Path(args.run_dir or Path("runs") / args.exp_name)
    source = evaluation_source(args)
    model = load_init(args.init) if args.init else SequencePolicy(NetConfig(dim=args.dim)).train()
    base_record = read_record(args.init)
    if args.resume:
        from maniskill_recon.policies.checkpoint import load_checkpoint

        model = load_checkpoint(run_dir / "policy.safetensors")[0].train()
        base_record = read_record(run_dir / "policy.safetensors")[:-1]
    rates = {"actor_lr": args.actor_lr, "critic_lr": args.critic_lr}
    details = {"gail_reward": args.gail, "gail_coef": args.gail_coef if args.gail else 0.0}
    model.share_memory()
    opt = SharedAdam(param_groups(model, args.actor_lr, args.critic_lr))
    start_step = load_training_state(run_dir, model, opt) if args.resume else 0
    target = copy.deepcopy(model).eval().share_memory()
    eval_model = copy.deepcopy(model).eval()
    ctx = mp.get_context(args.start_method)
    counter, lock = ctx.Value("q", start_step, lock=False), ctx.Lock()
    nproc = max(args.num_workers, 1)
    updates = ctx.Array("q", nproc, lock=False)

    writer = tensorboard_writer(args, run_dir)
    from tqdm import tqdm

    pbar = tqdm(total=args.total_steps, initial=start_step, disable=not args.progress, desc="a3c")
    history: list[dict[str, float]] = []
    next_eval = (start_step // args.eval_interval + 1) * args.eval_interval
    t0, steps_done, last_step = time.time(), 0, start_step

    def evaluate_and_save(step: int) -> dict[str, float]:
        eval_model.load_state_dict(model.state_dict())
        result = evaluate_policy(eval_model, source, args.eval_episodes, max_steps=args.max_episode_steps)
        result["step"] = step
        history.append(result)
        if writer:
            for k, v in result.items():
                writer.add_scalar(f"eval/{k}", v, step)
        record = [*base_record, stage("a3c", args, step, rates, args.init, **details)]
        save_training_state(
            run_dir,
            eval_model,
            opt,
            step,
            {"algo": "a3c", "task": args.task, "eval": result, "training": record},
        )
        pbar.set_postfix(success=f"{result['success_rate']:.2f}")
        return result

    def log(stats: dict[str, Any]) -> None:
        nonlocal next_eval, last_step, steps_done
        if stats.get("finished"):
            return
        step = stats["T"]
        pbar.update(max(step - last_step, 0))
        steps_done += stats["steps"]
        last_step = max(last_step, step)
        if writer:
            for k in ("loss_pi", "loss_v", "entropy", "grad_norm"):
                writer.add_scalar(f"losses/{k}", stats[k], step)
            for ep in stats["episodes"]:
                writer.add_scalar("charts/episodic_return", ep["return"], step)
                writer.add_scalar("charts/episodic_length", ep["length"], step)
                writer.add_scalar("charts/success", ep["success"], step)
            writer.add_scalar("charts/SPS", steps_done / max(time.time() - t0, 1e-9), step)
        if step >= next_eval:
            next_eval = (step // args.eval_interval + 1) * args.eval_interval
            evaluate_and_save(step)

    if start_step == 0:  # the starting point of the learning curve (the IL policy's level with --init)
        evaluate_and_save(0)
    if args.ray_address:
        run_ray(args, model, target, opt, counter, lock, updates, log, start_step)
    elif args.num_workers == 0:
        worker = Worker(args, 0, model.config, start_step)
        while counter.value < args.total_steps:
            grads, stats = worker.gradients(model.state_dict(), target, counter.value / args.total_steps)
            apply_gradients(model, opt, grads)
            updates[0] += 1
            stats["T"] = count_steps(counter, lock, stats["steps"], args.target_interval, model, target)
            log(stats)
    else:
        out_queue = ctx.Queue()
        procs = [
            ctx.Process(
                target=worker_process,
                daemon=True,
                args=(
                    r,
                    args,
                    model,
                    target,
                    opt.shared_state,
                    counter,
                    lock,
                    updates,
                    out_queue,
                    start_step,
                ),
            )
            for r in range(args.num_workers)
        ]
        for p in procs:
            p.start()
        finished = 0
        while finished < len(procs):
            try:
                stats = out_queue.get(timeout=1.0)
            except queue_mod.Empty:
                if not any(p.is_alive() for p in procs):
                    break
                continue
            finished += bool(stats.get("finished"))
            log(stats)
        for p in procs:
            p.join(timeout=30)
        if any(p.exitcode for p in procs):
            raise RuntimeError(f"a worker failed (exit codes {[p.exitcode for p in procs]})")

    wall = time.time() - t0
    final = evaluate_and_save(int(counter.value))
    pbar.close()
    if writer:
        writer.close()
    summary = {
        "algo": "a3c",
        "start_step": start_step,
        "step": int(counter.value),
        "final": final,
        "history": history,
        "worker_updates": list(updates),
        "wall_s": wall,
        "steps_per_s": steps_done / max(wall, 1e-9),
        "run_dir": str(run_dir),
    }
    write_json(run_dir / "summary.json", summary)
    return summary


def run_ray(
    args: Args,
    model: SequencePolicy,
    target: SequencePolicy,
    opt: torch.optim.Optimizer,
    counter: Any,
    lock: Any,
    updates: Any,
    log: Callable[[dict[str, Any]], None],
    start_step: int,
) -> None:
    """Workers as Ray actors; the driver owns theta and applies each gradient as it arrives."""
    ray = import_ray()
    ray.init(address=None if args.ray_address == "local" else args.ray_address, ignore_reinit_error=True)
    remote = ray.remote(num_cpus=1)(RayWorker)
    workers = [
        remote.remote(args, r, asdict(model.config), start_step) for r in range(max(args.num_workers, 1))
    ]
    target_version, sent = 0, [-1] * len(workers)

    def submit(r: int) -> Any:
        tw = None if sent[r] == target_version else ray.put(target.state_dict())
        sent[r] = target_version
        return workers[r].gradients.remote(ray.put(model.state_dict()), tw, counter.value / args.total_steps)

    pending = {submit(r): r for r in range(len(workers))}
    while pending:
        (ready,), _ = ray.wait(list(pending), num_returns=1)
        r = pending.pop(ready)
        grads, stats = ray.get(ready)
        apply_gradients(model, opt, grads)
        updates[r] += 1
        before = counter.value
        stats["T"] = count_steps(counter, lock, stats["steps"], args.target_interval, model, target)
        target_version += before // args.target_interval != stats["T"] // args.target_interval
        log(stats)
        if counter.value < args.total_steps:
            pending[submit(r)] = r


if __name__ == "__main__":
    summary = main(tyro.cli(Args))
    print({k: v for k, v in summary.items() if k != "history"}, file=sys.stderr)
