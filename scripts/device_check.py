"""Device check: the GPU paths against the CPU, one command (at most about 10 minutes on a GPU).

    python scripts/device_check.py                      # on a CUDA machine
    python scripts/device_check.py --device cpu --small # the same code on the CPU, tiny sizes (tests)

1. **Planning env** (:class:`~maniskill_recon.envs.BatchedSpacecraftReconfigEnv`) at N = 4,096 and
   65,536 (``--small``: 64 and 256): a CPU env and a ``--device`` env start from the same states
   (the CPU env's scrambles, copied), take the same random actions (drawn on the CPU from the CPU
   masks), and every step's observations (masks included), rewards, terminations and truncations
   must be identical. Envs that finish are re-synchronised from the CPU (each device draws its own
   next scramble). Env-steps/s of both are printed.
2. **SpacecraftHandling-v1** on ``physx_cuda`` at 64 and 1,024 parallel envs (``--device cpu``:
   ``physx_cpu`` with 1 env) with the dynamic payload of ``latch="scene"`` (every body and both
   latch drives of every env made before GPU initialisation, the latches switched by their
   stiffness and target: :mod:`maniskill_recon.sim.handling_latch`): the scripted carry of every
   env's episode (``pd_joint_pos``, no start noise); every env must dock (success: a latch that
   did not switch leaves the module in its cell, or behind), and a few of them are rerun as fixed
   episodes on ``physx_cpu`` with the same latch (the same task and setup): both must succeed, at success
   steps within ``--step-tol`` and docking errors within ``--pos-tol-mm`` / ``--angle-tol-deg`` of
   each other.

One ``[ok]`` / ``[FAIL]`` line per check; exit 0 when all pass, 1 when one fails, 2 on bad input or
``--device cuda`` without a CUDA device (one line). ``--json PATH`` writes the measurements.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp())

#: The planning env's state (what a step reads); masks and satisfaction are recomputed from it.
STATE = (
    "cells",
    "orient",
    "types",
    "t_cells",
    "t_types",
    "t_orient",
    "t_keys",
    "type_match",
    "steps",
    "task_index",
)
FULL = dict(planning=(4096, 65536), handling=(64, 1024), planning_steps=16, cpu_refs=4)
SMALL = dict(planning=(64, 256), handling=(1,), planning_steps=8, cpu_refs=1)


class Report:
    """The check lines and the measurements."""

    def __init__(self) -> None:
        self.failed: list[str] = []
        self.data: dict[str, Any] = {}

    def check(self, name: str, ok: bool, detail: str = "") -> None:
        print(f"[{'ok' if ok else 'FAIL'}] {name} {detail}".rstrip(), flush=True)
        if not ok:
            self.failed.append(name)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


# -- 1. the planning env ---------------------------------------------------------------------------
def copy_state(src: Any, dst: Any, ids: torch.Tensor | None = None) -> None:
    """``dst``'s state tensors (of envs ``ids``, default all) set to ``src``'s; masks refreshed."""
    for name in STATE:
        s, d = getattr(src, name), getattr(dst, name)
        if ids is None:
            d.copy_(s.to(d.device))
        else:
            d[ids.to(d.device)] = s[ids].to(d.device)
    dst._refresh(None if ids is None else ids.to(dst.device))


def planning_check(report: Report, device: str, n: int, steps: int) -> None:
    from maniskill_recon.assets import default_task
    from maniskill_recon.envs import BatchedSpacecraftReconfigEnv, ScrambleSource

    def make(dev: str) -> Any:
        source = ScrambleSource(default_task(), 1, 16)
        return BatchedSpacecraftReconfigEnv(
            num_envs=n, tasks=source, device=dev, full_mask=False, seed=1, max_steps=max(steps * 3 // 4, 1)
        )

    cpu, dev = make("cpu"), make(device)
    cpu.reset(seed=1)
    dev.reset(seed=1)
    copy_state(cpu, dev)
    same = torch.equal(cpu.move_masks(), dev.move_masks().cpu())
    gen = torch.Generator().manual_seed(0)
    spent = {"cpu": 0.0, "checked": 0.0}
    mismatches: list[str] = []
    resets = 0
    for t in range(steps):
        legal = cpu.move_masks().flatten(1)
        move = (torch.rand(legal.shape, generator=gen) * legal).argmax(1)
        action = move * 24 + torch.randint(24, (n,), generator=gen)
        out = {}
        for name, env in (("cpu", cpu), ("checked", dev)):
            _sync(device)
            t0 = time.perf_counter()
            out[name] = env.step(action.to(env.device))
            _sync(device)
            spent[name] += time.perf_counter() - t0
        (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) = out["cpu"], out["checked"]
        ended = te1 | tr1
        for key in o1:  # an env that ended shows its next (device-drawn) start: compare its last obs
            if not torch.equal(o1[key][~ended], o2[key].cpu()[~ended]):
                mismatches.append(f"step {t} obs[{key}]")
            if key in i1.get("final_obs", {}) and not torch.equal(
                i1["final_obs"][key][ended], i2["final_obs"][key].cpu()[ended]
            ):
                mismatches.append(f"step {t} final_obs[{key}]")
        for key, a, b in (("reward", r1, r2), ("terminated", te1, te2), ("truncated", tr1, tr2)):
            if not torch.equal(a, b.cpu()):
                mismatches.append(f"step {t} {key}")
        done = ended.nonzero().flatten()
        resets += done.numel()
        if done.numel():
            copy_state(cpu, dev, done)
    rate = {k: steps * n / max(v, 1e-9) for k, v in spent.items()}
    label = f"planning env N={n:,}"
    report.check(f"{label}: {device} masks == cpu masks at the start", same)
    report.check(
        f"{label}: {steps} steps, observations/rewards/terminations identical on {device} and cpu",
        not mismatches,
        f"({resets} episode ends re-synchronised)" if not mismatches else f"(first: {mismatches[0]})",
    )
    print(f"  env-steps/s: cpu {rate['cpu']:,.0f}  {device} {rate['checked']:,.0f}", flush=True)
    report.data[f"planning_{n}"] = dict(
        steps=steps, resets=resets, mismatches=mismatches[:20], steps_per_s=rate
    )


# -- 2. the handling task --------------------------------------------------------------------------
def _episode(u: Any, i: int) -> tuple[Any, Any]:
    """(task, setup) env ``i`` runs: drawn at the reset, or the fixed episode."""
    return u._episodes.get(i, (u.task, u._scene_setup))


def _scripted_run(env: Any, seed: int | None, steps_after: int) -> dict[str, Any]:
    """Play every env's scripted targets (the last one held ``steps_after`` more steps)."""
    u = env.unwrapped
    env.reset(seed=seed)
    n = u.num_envs
    dt = 1.0 / u.CONTROL_FREQ
    rows = [_episode(u, i)[1].joint_targets(dt).astype(np.float32) for i in range(n)]
    length = max(len(r) for r in rows) + steps_after
    plan = np.stack([np.concatenate([r, np.repeat(r[-1:], length - len(r), 0)]) for r in rows], axis=1)
    first = np.full(n, -1)
    pos_err, ang_err = np.full(n, np.nan), np.full(n, np.nan)
    t0 = time.perf_counter()
    for t in range(length):
        _, _, _, _, info = env.step(torch.as_tensor(plan[t], device=u.device))
        success = info["success"].cpu().numpy().reshape(-1)
        new = success & (first < 0)
        if new.any():
            first[new] = t + 1
            pos_err[new] = info["dock_pos_error"].cpu().numpy().reshape(-1)[new]
            ang_err[new] = info["dock_angle_error"].cpu().numpy().reshape(-1)[new]
    wall = time.perf_counter() - t0
    episodes = [_episode(u, i) for i in range(n)]
    return dict(first=first, pos_err=pos_err, ang_err=ang_err, steps=length, wall=wall, episodes=episodes)


def _make_handling(backend: str, n: int, **kwargs: Any) -> Any:
    import gymnasium as gym

    import maniskill_recon  # noqa: F401  (registers the ids)

    return gym.make(
        "SpacecraftHandling-v1",
        num_envs=n,
        sim_backend=backend,
        render_backend="cpu" if backend == "physx_cpu" else "gpu",
        obs_mode="state",
        control_mode="pd_joint_pos",
        robot_init_qpos_noise=0.0,  # the CPU rerun starts where the device's env starts
        latch="scene",
        **kwargs,
    )


def handling_check(report: Report, device: str, n: int, refs: int, args: argparse.Namespace) -> None:
    backend = "physx_cpu" if device == "cpu" else "physx_cuda"
    label = f"handling {backend} x{n}"
    t0 = time.perf_counter()
    env = _make_handling(backend, n)
    made = time.perf_counter() - t0
    try:
        run = _scripted_run(env, args.seed, args.steps_after)
    finally:
        env.close()
    ok = run["first"] > 0
    report.check(f"{label}: the scripted carry docks in every env", bool(ok.all()), f"({ok.sum()}/{n})")
    rate = run["steps"] * n / run["wall"]
    print(f"  {backend} x{n}: make {made:.1f} s, {run['steps']} steps, {rate:,.0f} env-steps/s", flush=True)
    diffs = []
    for i in range(min(refs, n)):
        task, setup = run["episodes"][i]
        cpu_env = _make_handling("physx_cpu", 1, task=task, setup=setup)
        try:
            ref = _scripted_run(cpu_env, None, args.steps_after)
        finally:
            cpu_env.close()
        diffs.append(
            dict(
                env=i,
                cpu_success=bool(ref["first"][0] > 0),
                device_success=bool(run["first"][i] > 0),
                step_diff=int(abs(ref["first"][0] - run["first"][i])),
                pos_diff_mm=float(abs(ref["pos_err"][0] - run["pos_err"][i]) * 1e3),
                angle_diff_deg=float(math.degrees(abs(ref["ang_err"][0] - run["ang_err"][i]))),
            )
        )
    close = [
        d["cpu_success"]
        and d["device_success"]
        and d["step_diff"] <= args.step_tol
        and d["pos_diff_mm"] <= args.pos_tol_mm
        and d["angle_diff_deg"] <= args.angle_tol_deg
        for d in diffs
    ]
    worst = max(diffs, key=lambda d: (d["step_diff"], d["pos_diff_mm"])) if diffs else {}
    report.check(
        f"{label}: {len(diffs)} env(s) rerun on physx_cpu agree (success, step, dock error)",
        bool(diffs) and all(close),
        f"(worst: {worst})",
    )
    report.data[f"handling_{n}"] = dict(
        backend=backend, successes=int(ok.sum()), steps=run["steps"], make_s=made,
        env_steps_per_s=rate, cpu_reruns=diffs,
    )  # fmt: skip


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cuda", help="torch device of the checked runs: cuda (default) or cpu")
    p.add_argument("--small", action="store_true", help="tiny sizes (planning 64 and 256 envs, handling 1)")
    p.add_argument("--only", choices=["planning", "handling"], help="run one part")
    p.add_argument("--seed", type=int, default=0, help="handling: episode seed of the reset")
    p.add_argument("--steps-after", type=int, default=40, help="handling: steps the last target is held")
    p.add_argument("--step-tol", type=int, default=20, help="handling: success steps may differ this much")
    p.add_argument("--pos-tol-mm", type=float, default=1.0, help="handling: dock position error difference")
    p.add_argument("--angle-tol-deg", type=float, default=0.25, help="handling: dock angle error difference")
    p.add_argument("--json", help="write the measurements here")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    device = args.device
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        print(f"device_check: --device must be cpu or cuda, not {device!r}", file=sys.stderr)
        return 2
    if device != "cpu" and not torch.cuda.is_available():
        print(
            "device_check: no CUDA device (torch.cuda.is_available() is False): "
            "run it on a GPU machine, or use --device cpu --small",
            file=sys.stderr,
        )
        return 2
    sizes = SMALL if args.small else FULL
    report = Report()
    name = torch.cuda.get_device_name(0) if device != "cpu" else "cpu"
    print(f"device: {name}; torch {torch.__version__}", flush=True)
    report.data["device"] = name
    if args.only in (None, "planning"):
        for n in sizes["planning"]:
            planning_check(report, device, n, sizes["planning_steps"])
    if args.only in (None, "handling"):
        for n in sizes["handling"] if device != "cpu" else (1,):
            try:
                handling_check(report, device, n, sizes["cpu_refs"], args)
            except Exception as err:  # report and go on: the other checks still count
                report.check(f"handling x{n} ran", False, f"({type(err).__name__}: {err})")
    report.data["failed"] = report.failed
    if args.json:
        from maniskill_recon.model.files import write_json_atomic

        write_json_atomic(Path(args.json), json.loads(json.dumps(report.data, default=_plain)))
    return 1 if report.failed else 0


def _plain(x: Any) -> Any:
    return x.item() if isinstance(x, np.generic) else str(x)


if __name__ == "__main__":
    sys.exit(main())
