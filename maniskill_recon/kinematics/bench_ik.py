"""Benchmark: closed-form walker5 IK vs SAPIEN's numerical (CLIK) IK.

Run with ``recon bench kinematics [--out-dir leaderboard]`` (10,000 poses, 500 for SAPIEN), or
``python -m maniskill_recon.kinematics.bench_ik [--n 10000] [--n-sapien 500] [--seed 0] [--out-dir D]``.

Poses are ``fk(q)`` for joint vectors drawn uniformly within the joint limits, so every pose is
reachable. Errors are measured with our own double-precision ``fk``: position error in metres and
rotation error as the angle of ``R_ik^T R_target``. SAPIEN's ``Pose`` is float32, which bounds
what its IK can achieve (~1e-7). Prints the table; with an output folder also writes it there.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np

from .batch import fk_batch, ik_batch
from .closed_form import ik
from .constants import JOINT_LIMITS_RAD


def pose_errors(T: np.ndarray, T_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m) and rotation angle error (rad) between ``(N, 4, 4)`` pose stacks."""
    pos = np.linalg.norm(T[:, :3, 3] - T_ref[:, :3, 3], axis=-1)
    # ||R1 - R2||_F = 2 sqrt(2) sin(theta / 2): accurate for tiny angles, unlike arccos(trace).
    frob = np.linalg.norm(T[:, :3, :3] - T_ref[:, :3, :3], axis=(-2, -1))
    rot = 2.0 * np.arcsin(np.clip(frob / (2.0 * math.sqrt(2.0)), 0.0, 1.0))
    return pos, rot


def best_time(fn: Callable[[], object], repeats: int) -> float:
    """Best wall time of ``repeats`` runs (least disturbed by other load on the machine)."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_closed_form(T: np.ndarray) -> dict[str, float]:
    n = len(T)
    sols, valid = ik_batch(T)
    pos, rot = pose_errors(fk_batch(sols[valid]), np.repeat(T, valid.sum(1), axis=0))
    t_batch = best_time(lambda: ik_batch(T), 5)
    m = min(n, 2000)
    t_single = best_time(lambda: [ik(T[i]) for i in range(m)], 3) / m
    lo, hi = np.array(JOINT_LIMITS_RAD).T
    inside = np.all((sols[valid] >= lo) & (sols[valid] <= hi), axis=-1)
    return {
        "solved": float(valid.any(1).mean()),
        "in_limits": float(inside.mean()),
        "branches": float(valid.sum(1).mean()),
        "pos_err": float(pos.max()),
        "rot_err": float(rot.max()),
        "batch_pose_s": n / t_batch,
        "single_s": t_single,
    }


def bench_sapien(T: np.ndarray, q_true: np.ndarray, seed: int) -> dict[str, dict[str, float]]:
    """CLIK from a cold start (q = 0) and from a warm start (true q + 0.2 rad noise)."""
    import sapien

    from .sapien_model import FOOT_B_INDEX, load_walker5

    _scene, art = load_walker5()
    model = art.create_pinocchio_model()
    rng = np.random.default_rng(seed + 1)
    lo, hi = np.array(JOINT_LIMITS_RAD).T
    starts = {"cold": np.zeros_like(q_true), "warm": q_true + rng.normal(0.0, 0.2, q_true.shape)}
    mask = np.ones(5, dtype=np.int32)
    out: dict[str, dict[str, float]] = {}
    for name, q0 in starts.items():
        qs = np.empty_like(q_true)
        ok = np.zeros(len(T), dtype=bool)
        t0 = time.perf_counter()
        for i in range(len(T)):
            qs[i], ok[i], _ = model.compute_inverse_kinematics(
                FOOT_B_INDEX, sapien.Pose(T[i]), q0[i], mask, eps=1e-6, max_iterations=1000, dt=0.1, damp=1e-6
            )
        dt = (time.perf_counter() - t0) / len(T)
        pos, rot = pose_errors(fk_batch(qs), T)
        # CLIK ignores joint limits: count solutions that are inside them modulo 2*pi.
        wrapped = (qs + np.pi) % (2 * np.pi) - np.pi
        inside = np.all((wrapped >= lo - 1e-9) & (wrapped <= hi + 1e-9), axis=1)
        out[name] = {
            "solved": float(ok.mean()),
            "in_limits": float(inside.mean()),
            "pos_err": float(pos.max()),
            "pos_err_med": float(np.median(pos)),
            "rot_err": float(rot.max()),
            "single_s": dt,
        }
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10_000, help="random reachable poses")
    parser.add_argument("--n-sapien", type=int, default=500, help="subsample for SAPIEN's CLIK")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out-dir", help="also write kinematics.{md,csv,json} with provenance here")
    args = parser.parse_args(argv)
    rest = sys.argv[1:] if argv is None else list(argv)
    run(
        args.n,
        args.n_sapien,
        args.seed,
        args.out_dir,
        ["python", "-m", "maniskill_recon.kinematics.bench_ik", *rest],
    )


def run(n: int, n_sapien: int, seed: int, out_dir: str | None, command: Sequence[str]) -> None:
    """Benchmark the closed form against SAPIEN's CLIK on ``n`` random reachable poses; print the table
    and, with ``out_dir``, write ``kinematics.{md,csv,json}`` whose provenance names ``command``."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array(JOINT_LIMITS_RAD).T
    q = rng.uniform(lo, hi, size=(n, 5))
    T = fk_batch(q)

    cf = bench_closed_form(T)
    k = min(n_sapien, n)
    sp = bench_sapien(T[:k], q[:k], seed)

    print(f"walker5 IK benchmark: {n} random reachable poses (SAPIEN CLIK on first {k})")
    rows = [
        ("closed form, single", cf, cf["single_s"]),
        ("closed form, batched", cf, 1.0 / cf["batch_pose_s"]),
        *((f"SAPIEN CLIK, {name}", r, r["single_s"]) for name, r in sp.items()),
    ]
    cols = ("method", "solved", "in lim", "max pos err", "max rot err", "us/pose", "poses/s")
    widths = (22, 8, 8, 13, 13, 10, 12)
    hdr = f"{cols[0]:<{widths[0]}}" + "".join(f"{c:>{w}}" for c, w in zip(cols[1:], widths[1:], strict=True))
    print(hdr)
    print("-" * len(hdr))
    for label, r, sec in rows:
        cells = (
            f"{r['solved']:.1%}",
            f"{r['in_limits']:.0%}",
            f"{r['pos_err']:.1e}",
            f"{r['rot_err']:.1e}",
            f"{sec * 1e6:.2f}",
            f"{1.0 / sec:,.0f}",
        )
        print(f"{label:<{widths[0]}}" + "".join(f"{c:>{w}}" for c, w in zip(cells, widths[1:], strict=True)))
    print(f"closed form: {cf['branches']:.2f} branches per pose on average (CLIK returns one)")
    for name, r in sp.items():
        slow = r["single_s"] / cf["single_s"]
        print(
            f"ratio SAPIEN {name} / closed form: time per pose x{slow:.1f} vs single,"
            f" x{r['single_s'] * cf['batch_pose_s']:.0f} vs batched; max pos err"
            f" x{r['pos_err'] / max(cf['pos_err'], 1e-300):.1e} (median {r['pos_err_med']:.1e} m)"
        )

    if out_dir:
        write_leaderboard(out_dir, rows, cf, sp, command)


def run_kinematics_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """``recon bench kinematics``: 10,000 poses (500 for SAPIEN), or 500 (50) with ``--quick``, which
    writes nothing."""
    n, n_sapien = (500, 50) if args.quick else (10_000, 500)
    run(n, n_sapien, args.seed, None if args.quick else args.out_dir, argv)
    return 0


def write_leaderboard(out_dir: str, rows: list, cf: dict, sp: dict, command: Sequence[str]) -> None:
    from maniskill_recon.bench.provenance import provenance, write_tables

    table = [
        {
            "method": label,
            "solved_pct": 100 * r["solved"],
            "in_limits_pct": 100 * r["in_limits"],
            "max_pos_err_m": r["pos_err"],
            "max_rot_err_rad": r["rot_err"],
            "us_per_pose": sec * 1e6,
            "poses_per_s": 1.0 / sec,
        }
        for label, r, sec in rows
    ]
    ratios = {
        name: {"vs_single": r["single_s"] / cf["single_s"], "vs_batched": r["single_s"] * cf["batch_pose_s"]}
        for name, r in sp.items()
    }
    notes = (
        "Random reachable poses T = fk(q), q uniform in the joint limits. Closed form: every branch checked "
        "(FK(IK(T)) against T). SAPIEN: PinocchioModel.compute_inverse_kinematics on a subsample, from q = 0 "
        "(cold) or from the true q plus 0.2 rad noise (warm). Time ratios SAPIEN / closed form: "
        + "; ".join(
            f"{k}: x{v['vs_single']:.1f} per single call, x{v['vs_batched']:.0f} per batched pose"
            for k, v in ratios.items()
        )
        + f". Closed form returns {cf['branches']:.2f} solutions per pose on average."
    )
    write_tables(
        out_dir,
        "kinematics",
        "walker5 inverse kinematics",
        provenance(command),
        list(table[0]),
        table,
        notes,
        {"ratios": ratios},
    )


if __name__ == "__main__":
    main()
