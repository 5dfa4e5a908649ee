"""``SpacecraftHandling-v1`` / ``SpacecraftWalkStep-v1`` as ManiSkill tasks: randomised episodes,
the full state across the grasp, the staged reward and ``fail``.

CPU only (physx_cpu, no camera). One handling env serves the module (building one costs seconds);
episodes are drawn from seeds, so each test names the ones it plays.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest
import torch

import maniskill_recon  # noqa: F401  (registers every env id)
from maniskill_recon.assets import SPACECRAFT_DIR, default_task
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import task_to_dict
from maniskill_recon.motion.oracle import ORACLE

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")  # ManiSkill + numpy 2

ENV_ID, WALK_ID = "SpacecraftHandling-v1", "SpacecraftWalkStep-v1"


def make(env_id: str = ENV_ID, **kwargs: object) -> gym.Env:
    kwargs.setdefault("obs_mode", "state")
    kwargs.setdefault("control_mode", "pd_joint_pos")
    return gym.make(env_id, render_backend="cpu", **kwargs)


@pytest.fixture(scope="module")
def env() -> Iterator[gym.Env]:
    e = make()
    yield e
    e.close()


def play(env: gym.Env, actions: np.ndarray) -> tuple[list[float], dict, bool]:
    """Step ``actions`` until the episode ends: per-step rewards, the last info, any ``fail``."""
    rewards, failed, info = [], False, {}
    for a in actions:
        _, r, terminated, truncated, info = env.step(a)
        rewards.append(float(r[0]))
        failed |= bool(info["fail"][0])
        if terminated[0] or truncated[0]:
            break
    return rewards, info, failed


# -- randomised episodes --------------------------------------------------------------------------
def test_each_reset_draws_an_executable_episode_from_its_seed(env: gym.Env) -> None:
    u = env.unwrapped
    cfg = default_task().initial
    seen = {}
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        s = u.setup
        # executable: the oracle carries the move out from that base
        assert ORACLE.plan(cfg, s.move, base_face=s.base).base == s.base
        np.testing.assert_allclose(u.agent.foot_a.pose.p[0].numpy(), s.base_pose[:3, 3], atol=1e-5)
        again, _ = env.reset(seed=seed)
        assert u.setup is s and torch.equal(obs, again)  # the seed alone rebuilds the episode
        seen[seed] = (s.move, s.base)
    assert len(set(seen.values())) == 2


def test_a_task_whose_best_first_move_is_not_executable_gets_an_executable_one() -> None:
    e = make(task="station16")  # raised "no base face from which walker5 can carry out" before
    try:
        e.reset(seed=0)
        u = e.unwrapped
        assert u.task.name == "station16"
        assert ORACLE.plan(u.task.initial, u.setup.move, base_face=u.setup.base).base == u.setup.base
    finally:
        e.close()


def test_task_specs_name_sources_and_bad_ones_are_refused() -> None:
    from maniskill_recon.sim.randomization import HandlingSampler, RandomStructures, task_source

    assert len(task_source(["default16", "tee8"]).bank()) == 2
    assert len(task_source(str(SPACECRAFT_DIR)).bank()) == len(list(SPACECRAFT_DIR.glob("*.task.json")))
    assert task_source(task_to_dict(default_task())).bank() == [default_task()]
    scramble = task_source({"scramble": "tee8", "min_depth": 2, "max_depth": 2})
    rng = np.random.default_rng(0)
    assert scramble.sample(rng).initial != scramble.base.initial
    assert isinstance(task_source({"random": 5}), RandomStructures)
    task, setup = HandlingSampler(task_source({"random": 5})).sample(np.random.default_rng(1))
    assert task.num_modules == 5 and ORACLE.plan(task.initial, setup.move, setup.base).base == setup.base
    with pytest.raises(ReconError, match="'scramble' or 'random'"):
        task_source({"shuffle": 3})
    with pytest.raises(ReconError, match="at least 2 modules"):
        task_source({"random": 1})
    with pytest.raises(ReconError, match="no such file"):
        task_source("no-such-task")


def test_no_episode_is_a_move_that_leaves_its_module_as_it_is() -> None:
    """legal_moves holds the in-place move to a module's own orientation (a no-op); the sampler
    skips it. Seeds 17 and 22 of default16 drew one (an episode without a carry) before."""
    from maniskill_recon.model import Move
    from maniskill_recon.sim.randomization import HandlingSampler, is_no_op, task_source

    config = default_task().initial
    noop = [m for m in config.legal_moves() if is_no_op(config, m)]
    assert noop  # the positive control: such moves exist ...
    m = noop[0]
    turned = Move.make(m.module, m.onto, m.face, (config.orientations[config.ids.index(m.module)] + 1) % 24)
    assert not is_no_op(config, turned)  # ... and turning the module in place is a move
    sampler = HandlingSampler(task_source(None))
    for seed in (17, 22):
        task, setup = sampler.sample(np.random.default_rng(seed))
        assert not is_no_op(task.initial, setup.move)


def test_a_partial_reset_draws_a_move_of_the_loaded_scene(env: gym.Env) -> None:
    sampler = env.unwrapped.sampler  # what a reset with options["env_idx"] asks of it
    task, first = sampler.sample(np.random.default_rng(0))
    for seed in range(1, 3):
        t, s = sampler.sample(np.random.default_rng(seed), task=task, module=first.move.module)
        assert t is task and s.move.module == first.move.module


# -- full state ---------------------------------------------------------------------------------
def test_a_state_saved_before_the_grasp_replays_exactly_after_it(env: gym.Env) -> None:
    u = env.unwrapped
    env.reset(seed=0)
    actions = u.scripted_actions()
    k = u.setup.latch_step(1.0 / u.CONTROL_FREQ) - 15  # a few steps short of the latch
    for a in actions[:k]:
        env.step(a)
    state, flat = u.get_state_dict(), u.get_state()
    expected, *_ = env.step(actions[k])
    for a in actions[k + 1 : k + 40]:
        *_, info = env.step(a)
    assert bool(info["is_grasped"][0])
    for restore in (lambda: u.set_state_dict(state), lambda: u.set_state(flat)):
        restore()
        assert not bool(u.evaluate()["is_grasped"][0]) and u.carried._bodies[0].kinematic
        got, *_ = env.step(actions[k])
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)
        for a in actions[k + 1 : k + 40]:
            *_, info = env.step(a)
        assert bool(info["is_grasped"][0])
    # positive control: the bodies alone (ManiSkill's state without the latch) keep the grasp
    u.set_state_dict({key: v for key, v in state.items() if key != "task"})
    assert bool(u.evaluate()["is_grasped"][0])
    with pytest.raises(ValueError, match="carries module index"):
        u.set_state_dict(
            {**state, "task": {**state["task"], "carried_index": state["task"]["carried_index"] + 1}}
        )


# -- reward and fail ------------------------------------------------------------------------------
def test_scripted_reward_climbs_to_the_maximum_and_beats_a_random_policy(env: gym.Env) -> None:
    u = env.unwrapped
    env.reset(seed=0)
    scripted, info, failed = play(env, u.scripted_actions())
    assert bool(info["success"][0]) and not failed
    assert scripted[-1] == pytest.approx(1.0) and max(scripted[:-1]) < 1.0
    assert np.mean(np.diff(scripted) >= -1e-3) >= 0.9  # mostly increasing
    assert 0.1 < scripted[0] / 0.2 < 0.5  # a stage starts near 1 - tanh(1) of its range, not at 0
    # a random policy in pd_joint_delta_pos's action range (targets within MAX_DELTA_RAD of q)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    random = []
    for _ in scripted:
        q = u.agent.robot.get_qpos()[0].numpy()
        a = (q + u.agent.MAX_DELTA_RAD * rng.uniform(-1, 1, 5)).astype(np.float32)
        _, r, terminated, truncated, _ = env.step(a)
        random.append(float(r[0]))
        if terminated[0] or truncated[0]:
            break
    assert np.sum(random) < 0.3 * np.sum(scripted)


def test_driving_the_arm_into_the_structure_fails(env: gym.Env) -> None:
    u = env.unwrapped
    env.reset(seed=0)
    q = u.agent.robot.get_qpos()[0].numpy()
    failed = False
    for sign in (1.0, -1.0):  # fold the arm over, one way or the other, into the structure
        env.reset(seed=0)
        push = q + sign * np.array([0.0, 2.0, 2.0, 0.0, 0.0])
        _, info, failed = play(env, np.linspace(q, push, 60).astype(np.float32))
        if failed:
            break
    assert failed and bool(u._unexpected_contact()[0]) and not bool(info["success"][0])
    env.reset(seed=0)  # foot_b's roll driven past its stop (+pi), clear of everything
    target = q.astype(np.float32).copy()
    target[4] = np.pi + 0.5
    _, info, failed = play(env, np.repeat(target[None], 200, 0))
    assert failed and bool(u._joints_at_limit()[0]) and not bool(u._unexpected_contact()[0])


def test_walk_step_scripted_swing_docks_and_reward_is_staged() -> None:
    e = make(WALK_ID)
    try:
        u = e.unwrapped
        e.reset(seed=3)
        rewards, info, failed = play(e, u.scripted_actions())
        assert bool(info["success"][0]) and not failed and rewards[-1] == pytest.approx(1.0)
        assert np.mean(np.diff(rewards) >= -1e-3) >= 0.8
    finally:
        e.close()


def test_the_recorded_spec_names_the_package_and_stores_a_task_object_as_json() -> None:
    import json

    from gymnasium.envs.registration import EnvSpec

    from maniskill_recon.sim.episode_mixin import EpisodeMixin
    from maniskill_recon.sim.randomization import task_source

    holder = EpisodeMixin()
    holder.spec = EnvSpec(ENV_ID, kwargs={"task": [default_task(), "tee8"], "obs_mode": "state"})
    assert holder.spec.id == f"maniskill_recon:{ENV_ID}"
    stored = json.loads(json.dumps(holder.spec.kwargs))  # what RecordEpisode writes
    assert stored["task"][1] == "tee8" and task_source(stored["task"]).bank()[0] == default_task()
