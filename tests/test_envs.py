"""The planning environments: batched legality equals the reference model, and the gymnasium contract."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

import maniskill_recon  # noqa: F401  (registers the env)
from maniskill_recon.assets import bundled_task, default_task
from maniskill_recon.envs import BatchedSpacecraftReconfigEnv, ScrambleSource, SpacecraftReconfigEnv
from maniskill_recon.envs.action_layout import decode, encode, num_actions
from maniskill_recon.envs.batched_core import LatticeKernels
from maniskill_recon.envs.single import move_mask
from maniskill_recon.model.generators import random_configuration, random_legal_move, random_task
from maniskill_recon.model.lattice import is_connected
from maniskill_recon.model.moves import Move


def random_states(n: int, count: int, rng: np.random.Generator):
    states = []
    for _ in range(count):
        config = random_configuration(n, rng)
        for _ in range(int(rng.integers(0, 6))):
            config = config.apply_unchecked(random_legal_move(config, rng))
        states.append(config)
    return states


def tensors(states):
    cells = torch.tensor([s.cells for s in states], dtype=torch.long)
    orient = torch.tensor([s.orientations for s in states], dtype=torch.long)
    return cells, orient


def test_action_layout_round_trip():
    n = 7
    seen = set()
    for i in range(n):
        for j in range(n):
            for k in range(6):
                for o in (0, 13, 23):
                    a = encode(n, i, j, k, o)
                    assert decode(n, a) == (i, j, k, o) and 0 <= a < num_actions(n)
                    seen.add(a)
    assert len(seen) == n * n * 6 * 3


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 16))
def test_batched_mask_equals_single_env_mask(seed, n):
    """64 random states per example; 40 examples per run: thousands of states."""
    rng = np.random.default_rng(seed)
    states = random_states(n, 64, rng)
    batched = LatticeKernels(n).move_mask(*tensors(states)).numpy()
    for b, config in enumerate(states):
        np.testing.assert_array_equal(batched[b], move_mask(config))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 9))
def test_single_env_mask_equals_reference_legality(seed, n):
    rng = np.random.default_rng(seed)
    (config,) = random_states(n, 1, rng)
    mask = move_mask(config)
    for i in range(n):
        for j in range(n):
            for k in range(6):
                o = int(rng.integers(24))
                legal = config.illegal_reason(Move.make(config.ids[i], config.ids[j], k, o)) is None
                assert mask[i, j, k] == legal, (i, j, k)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 12))
def test_batched_steps_follow_the_reference_model(seed, n):
    """Random legal and illegal actions: batched state, LB and flags equal the single env's."""
    rng = np.random.default_rng(seed)
    tasks = [random_task(n, rng) for _ in range(8)]
    benv = BatchedSpacecraftReconfigEnv(num_envs=8, tasks=tasks, max_steps=1000, seed=seed)
    benv.reset(seed=seed)
    singles = []
    for b in range(8):
        env = SpacecraftReconfigEnv(tasks=tasks, max_steps=1000)
        idx = int(benv.task_index[b])
        env.reset(options={"task": tasks[idx]})
        singles.append(env)
    for _ in range(12):
        mask = benv.action_masks().numpy()
        actions = []
        for b in range(8):
            legal = np.flatnonzero(mask[b])
            use_legal = legal.size and rng.random() < 0.8
            actions.append(int(rng.choice(legal)) if use_legal else int(rng.integers(num_actions(n))))
        obs, reward, term, trunc, info = benv.step(torch.tensor(actions))
        for b, env in enumerate(singles):
            if term[b]:
                break
            s_obs, s_rew, s_term, _s_trunc, s_info = env.step(actions[b])
            assert s_info["illegal"] == bool(info["illegal"][b])
            assert s_rew == pytest.approx(float(reward[b]))
            np.testing.assert_array_equal(obs["cells"][b].numpy(), s_obs["cells"])
            np.testing.assert_array_equal(obs["orientations"][b].numpy(), s_obs["orientations"])
            np.testing.assert_array_equal(obs["action_mask"][b].numpy(), s_obs["action_mask"].astype(bool))
            assert is_connected([tuple(c) for c in s_obs["cells"]])
        if term.any():
            break


def test_gymnasium_env_checker_passes():
    env = gym.make("SpacecraftReconfig-v1", tasks=bundled_task("tee8"))
    check_env(env.unwrapped, skip_render_check=True)


def test_make_vec_gives_the_native_batched_env():
    venv = gym.make_vec("SpacecraftReconfig-v1", num_envs=32, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, BatchedSpacecraftReconfigEnv)
    obs, info = venv.reset(seed=1)
    assert obs["action_mask"].shape == (32, num_actions(16))
    assert info["lower_bound"].shape == (32,) and int(info["lower_bound"][0]) == default_task().lower_bound()


def test_reward_reaches_zero_and_terminates_at_the_goal():
    task = bundled_task("example-L4")
    plan_moves = [(2, 0, 5), (1, 0, 4), (3, 0, 0)]
    orients = [0, 0, next(o for o in range(24) if o == task.initial.orientations[3])]
    env = SpacecraftReconfigEnv(tasks=task)
    obs, info = env.reset(seed=0)
    rewards = []
    for (i, j, k), o in zip(plan_moves, orients, strict=True):
        obs, r, term, trunc, info = env.step(encode(4, i, j, k, o))
        rewards.append(r)
    assert rewards == [-2 / 4, -1 / 4, 0.0] and term and not trunc and info["is_success"]


def test_illegal_action_keeps_state_and_is_penalised():
    env = SpacecraftReconfigEnv(tasks=bundled_task("example-L4"), illegal_penalty=1.0)
    obs, _ = env.reset(seed=0)
    a = encode(4, 0, 1, 0, 0)  # moving the anchor
    obs2, r, term, trunc, info = env.step(a)
    assert info["illegal"] and r == pytest.approx(-3 / 4 - 1.0)
    np.testing.assert_array_equal(obs["cells"], obs2["cells"])


def test_truncation_and_same_step_autoreset():
    task = bundled_task("tee8")
    venv = BatchedSpacecraftReconfigEnv(num_envs=4, tasks=task, max_steps=3, seed=0)
    obs, _ = venv.reset()
    start = obs["cells"].clone()
    for _t in range(3):
        m = venv.move_masks().flatten(1).float()
        a = m.argmax(1) * 24
        obs, r, term, trunc, info = venv.step(a)
    assert trunc.all() and not term.any()
    assert info["_final_obs"].all()
    torch.testing.assert_close(obs["cells"], start)  # reset to the task's initial configuration
    assert (venv.steps == 0).all()


def test_partial_reset_only_touches_masked_envs():
    venv = BatchedSpacecraftReconfigEnv(num_envs=3, tasks=bundled_task("tee8"), seed=0)
    obs, _ = venv.reset()
    a = venv.move_masks().flatten(1).float().argmax(1) * 24
    moved, *_ = venv.step(a)
    obs, _ = venv.reset(options={"reset_mask": torch.tensor([True, False, False])})
    torch.testing.assert_close(obs["cells"][0], venv.bank["cells"][0])
    torch.testing.assert_close(obs["cells"][1:], moved["cells"][1:])


def test_batched_scramble_source_gives_valid_states_within_depth():
    base = default_task()
    venv = BatchedSpacecraftReconfigEnv(num_envs=256, tasks=ScrambleSource(base, 1, 6), seed=3)
    obs, info = venv.reset(seed=3)
    assert int(info["lower_bound"].max()) <= 6
    for b in range(0, 256, 17):
        cells = [tuple(c) for c in obs["cells"][b].tolist()]
        assert len(set(cells)) == 16 and is_connected(cells) and cells[0] == (0, 0, 0)


def test_batched_env_is_deterministic_for_a_seed():
    def run(seed):
        venv = BatchedSpacecraftReconfigEnv(
            num_envs=16, tasks=ScrambleSource(default_task(), 1, 8), seed=seed
        )
        obs, _ = venv.reset(seed=seed)
        return obs["cells"]

    torch.testing.assert_close(run(5), run(5))
    assert not torch.equal(run(5), run(6))


def test_type_indices_are_relational_only():
    task = bundled_task("tee8")
    env = SpacecraftReconfigEnv(tasks=task)
    obs, _ = env.reset(seed=0)
    same = obs["types"][:, None] == obs["target_types"][None, :]
    names = sorted(set(task.initial.types))
    for i, t in enumerate(task.initial.types):
        for e, entry in enumerate(task.target.entries):
            assert same[i, e] == (t == entry.type) and names[obs["types"][i]] == t


def test_scrambled_episodes_never_start_solved():
    base = bundled_task("example-L4")
    venv = BatchedSpacecraftReconfigEnv(num_envs=512, tasks=ScrambleSource(base, 1, 2), seed=0)
    _, info = venv.reset(seed=0)
    assert int(info["lower_bound"].min()) >= 1
    source = ScrambleSource(base, 1, 1)
    rng = np.random.default_rng(0)
    assert all(source.sample(rng).lower_bound() >= 1 for _ in range(200))


def test_reset_refuses_a_task_of_another_size():
    env = SpacecraftReconfigEnv(tasks=bundled_task("tee8"))
    with pytest.raises(ValueError, match="has 4 modules; this env has 8"):
        env.reset(options={"task": bundled_task("example-L4")})


def test_final_obs_holds_the_finished_episode():
    venv = BatchedSpacecraftReconfigEnv(num_envs=2, tasks=bundled_task("tee8"), max_steps=1, seed=0)
    venv.reset()
    a = venv.move_masks().flatten(1).float().argmax(1) * 24
    obs, _, _, trunc, info = venv.step(a)
    assert trunc.all()
    final = info["final_obs"]
    assert set(final) >= {"cells", "orientations", "types", "target_cells", "satisfied"}
    assert not torch.equal(final["cells"], obs["cells"])
