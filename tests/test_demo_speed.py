"""The demonstration generator's fast paths give what ManiSkill's own code gives (the state read
from the bodies, the buffered recorder's files, the lazy base draw), and the backend decisions of
the handling env are taken on the backend ManiSkill resolved."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import h5py
import numpy as np
import pytest
import torch

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")  # ManiSkill + numpy 2


def _same(a: object, b: object, path: str = "") -> None:
    """Exactly the same nested dict of tensors (dtype, shape, values; NaN equal to NaN)."""
    assert type(a) is type(b), path
    if isinstance(a, dict):
        assert list(a) == list(b), path
        for k in a:
            _same(a[k], b[k], f"{path}/{k}")
        return
    assert a.dtype == b.dtype and a.shape == b.shape, path
    assert torch.equal(torch.nan_to_num(a, nan=7.0), torch.nan_to_num(b, nan=7.0)), path


def test_the_state_read_from_the_bodies_is_maniskills_before_during_and_after_the_carry() -> None:
    from mani_skill.envs.sapien_env import BaseEnv

    from maniskill_recon.sim.demos import make_demo_env

    env = make_demo_env("SpacecraftHandling-v1", task="tee8")
    try:
        env.reset(seed=1)
        u = env.unwrapped
        assert u.carried.px_body_type == "dynamic"  # the module whose velocities must be read

        def check() -> None:
            ours = u.get_state_dict()
            ours.pop("task")
            _same(ours, BaseEnv.get_state_dict(u))

        check()
        seen = set()
        for a in u.scripted_actions():
            _, _, terminated, _, info = env.step(a)
            phase = (
                "docked"
                if bool(info["is_docked"][0])
                else "carry"
                if bool(info["is_grasped"][0])
                else "reach"
            )
            if phase not in seen:
                seen.add(phase)
                check()
            if bool(terminated[0]):
                break
        assert seen == {"reach", "carry", "docked"}
        # moving bodies have non-zero velocities in it (the read is not of a frozen scene)
        check()
    finally:
        env.close()


def _record(recorder: object, out: Path) -> tuple[dict, dict]:
    from maniskill_recon.sim.demos import make_demo_env, play_scripted

    kwargs = dict(trajectory_name="t", save_video=False, save_on_reset=False, record_reward=True)
    env = recorder(make_demo_env("SpacecraftWalkStep-v1", task="tee8"), output_dir=str(out), **kwargs)
    try:
        for seed in (0, 1):
            ok, _, _ = play_scripted(env, seed)
            env.flush_trajectory(save=ok)
    finally:
        env.close()
    data: dict = {}
    with h5py.File(out / "t.h5") as f:
        f.visititems(
            lambda name, obj: data.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None
        )
    return data, json.loads((out / "t.json").read_text())


def test_the_buffered_recorder_writes_the_files_of_maniskills_recorder(tmp_path: Path) -> None:
    from mani_skill.utils.wrappers.record import RecordEpisode

    from maniskill_recon.sim.demos import buffered_recorder

    ours, ours_meta = _record(buffered_recorder, tmp_path / "ours")
    theirs, theirs_meta = _record(RecordEpisode, tmp_path / "theirs")
    assert sorted(ours) == sorted(theirs) and "traj_1/env_states/articulations/walker5" in ours
    for name, value in theirs.items():
        assert ours[name].dtype == value.dtype and np.array_equal(ours[name], value, equal_nan=True), name
    assert len(ours["traj_0/actions"]) > 10 and len(ours["traj_0/obs"]) == len(ours["traj_0/actions"]) + 1
    assert ours_meta == theirs_meta


def test_the_payload_is_dynamic_on_the_resolved_cpu_backend() -> None:
    """``sim_backend="auto"`` with one env is the CPU: the carried module is a dynamic body (the
    decision was once taken on the unresolved keyword, which made "auto" kinematic)."""
    import maniskill_recon.sim  # noqa: F401  (registers the ids)

    env = gym.make("SpacecraftHandling-v1", task="tee8", sim_backend="auto", obs_mode="none",
                   render_backend="cpu")  # fmt: skip
    try:
        u = env.unwrapped
        assert u.backend.sim_backend == "physx_cpu" and u.dynamic_payload
        assert u.carried.px_body_type == "dynamic"
        half = u.carried._bodies[0].collision_shapes[0].half_size
        assert np.allclose(half, 0.25 - u.CARRIED_SHAPE_INSET_M)  # the dynamic body's inset box
    finally:
        env.close()


@pytest.mark.parametrize(
    "free_bus, check_fail, message",
    [
        (False, True, "check_fail=True needs sim_backend='physx_cpu'"),
        (True, False, "bus='free' runs on the CPU backend only"),
        (False, False, None),
    ],
)
def test_the_gpu_backend_refuses_what_it_does_not_support(
    free_bus: bool, check_fail: bool, message: str | None
) -> None:
    from maniskill_recon.sim.structure_env import SpacecraftStructureEnv

    def env(backend: str) -> SimpleNamespace:
        return SimpleNamespace(
            backend=SimpleNamespace(sim_backend=backend), free_bus=free_bus, check_fail=check_fail
        )

    SpacecraftStructureEnv._check_backend(env("physx_cpu"))  # the CPU supports all of it
    if message is None:
        SpacecraftStructureEnv._check_backend(env("physx_cuda"))
        return
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
        SpacecraftStructureEnv._check_backend(env("physx_cuda"))
    assert "\n" not in str(err.value)


def test_the_lazy_base_draw_gives_the_eager_draws_episodes_with_fewer_searches(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from maniskill_recon.sim.randomization import HandlingSampler, task_source

    def eager(sampler: HandlingSampler, rng: np.random.Generator) -> tuple:
        """The draw as it was: every move's bases enumerated, then one of them uniformly."""
        t = sampler.source.sample(rng)
        moves = t.initial.legal_moves()
        for k in rng.permutation(len(moves)).tolist():
            options = sampler.setups(t.initial, moves[k])
            if options:
                return t, options[int(rng.integers(len(options)))], len(options)
        raise AssertionError("no executable move")

    source = task_source("example-L4")
    lazy, ref = HandlingSampler(source), HandlingSampler(source)
    searches = []
    full = HandlingSampler.setups
    monkeypatch.setattr(
        HandlingSampler, "setups", lambda self, c, m: (searches.append(self), full(self, c, m))[1]
    )
    counts = []
    for seed in range(4):
        t, setup = lazy.sample(np.random.default_rng(seed))
        t_ref, setup_ref, n = eager(ref, np.random.default_rng(seed))
        counts.append(n)
        assert t is t_ref and (setup.move, setup.base, setup.grasp_face, setup.roll) == (
            setup_ref.move, setup_ref.base, setup_ref.grasp_face, setup_ref.roll
        )  # fmt: skip
    assert {1, 2} <= set(counts)  # both kinds of move were drawn: one base and two
    assert 0 < sum(s is lazy for s in searches) < sum(s is ref for s in searches)
