"""Closed-loop evaluator against the real simulator: the scripted expert succeeds, do-nothing and random
policies fail, chunks render only when requested, restored states start where they say."""
import dataclasses

import numpy as np
import pytest

from vlaos_core.evaluate import rollouts as ev
from vlaos_core.sim import EnvConfig, TabletopEnv, UnknownTaskError, get_suite, get_task, make_env

CFG = EnvConfig(image_size=32)


def long_task():
    return next(t for t in get_suite("long") if len(t.plan) >= 2)


class ConstantPolicy:
    """Returns the same action chunk every call and records what it was given."""

    def __init__(self, action=(0, 0, 0, 0, 0), chunk=1, needs_images=True):
        self.action = np.asarray(action, np.float32)
        self.chunk = chunk
        self.needs_images = needs_images
        self.batches, self.resets = [], []

    def reset(self, n):
        self.resets.append(n)

    def __call__(self, batch_obs, instructions):
        self.batches.append((batch_obs, instructions))
        return np.tile(self.action, (len(instructions), self.chunk, 1))


class RandomPolicy:
    needs_images = False

    def reset(self, n):
        self.rng = np.random.default_rng(0)

    def __call__(self, batch_obs, instructions):
        return self.rng.uniform(-1, 1, size=(len(instructions), 1, 5)).astype(np.float32)


def test_expert_policy_succeeds_and_batching_does_not_change_results():
    tasks = [get_suite("spatial")[0], long_task()]
    results = ev.evaluate(ev.ExpertPolicy(), tasks, 2, n_envs=3, seed=5, config=CFG, progress=False)
    assert [(r.task, r.seed) for r in results] == [(t.name, s) for t in tasks for s in (5, 6)]
    assert all(r.success for r in results)
    assert all(r.subtasks_completed == r.n_subtasks == len(get_task(r.task).plan) for r in results)
    assert all(0 < r.length < get_task(r.task).max_steps for r in results)
    # Same seeds, one env at a time: identical episodes (deterministic, independent of batching).
    again = ev.evaluate(ev.ExpertPolicy(), tasks, 2, n_envs=1, seed=5, config=CFG, progress=False)
    assert again == results
    table = ev.success_table(results)
    assert list(table.columns) == ["task", "episodes", "successes", "rate"]
    assert table["rate"].tolist() == [1.0, 1.0] and table["episodes"].tolist() == [2, 2]


def test_zero_and_random_policies_fail():
    task = get_suite("spatial")[0]
    zero = ev.evaluate(ConstantPolicy(needs_images=False), [task], 2, n_envs=2, config=CFG,
                       max_steps=25, progress=False)
    assert [r.success for r in zero] == [False, False]
    assert [r.length for r in zero] == [25, 25] and all(r.subtasks_completed == 0 for r in zero)
    rand = ev.evaluate(RandomPolicy(), [task], 3, n_envs=3, config=CFG, max_steps=80, progress=False)
    assert not any(r.success for r in rand)
    assert ev.evaluate(RandomPolicy(), [task], 3, n_envs=3, config=CFG, max_steps=80, progress=False) == rand
    assert ev.success_table(rand)["rate"].tolist() == [0.0]


def test_a_swapped_instruction_reaches_the_policy_and_success_stays_the_tasks():
    tasks = get_suite("goal")[:2]
    told = ev.swapped_instructions(tasks)
    assert told == {tasks[0].name: tasks[1].instruction, tasks[1].name: tasks[0].instruction}
    policy = ConstantPolicy(needs_images=False)
    results = ev.evaluate(policy, tasks, 1, n_envs=2, config=CFG, max_steps=3, progress=False, instructions=told)
    assert policy.batches[0][1] == [tasks[1].instruction, tasks[0].instruction]
    assert [r.task for r in results] == [t.name for t in tasks]
    with pytest.raises(ValueError, match="at least two tasks with different instructions"):
        ev.swapped_instructions(tasks[:1])


def count_observe_calls(monkeypatch):
    calls = []
    real_observe = TabletopEnv.observe

    def observe(self):
        calls.append(self)
        return real_observe(self)

    monkeypatch.setattr(TabletopEnv, "observe", observe)
    return calls


def test_chunks_render_only_when_a_chunk_is_requested(monkeypatch):
    calls = count_observe_calls(monkeypatch)
    policy = ConstantPolicy(chunk=4)
    task = get_suite("spatial")[0]
    results = ev.evaluate(policy, [task], 2, n_envs=2, config=CFG, max_steps=12, progress=False)
    assert [r.length for r in results] == [12, 12]
    # Requests at steps 0, 4, 8 in each of two envs; each request renders exactly once.
    assert len(policy.batches) == 3 and len(calls) == 6
    assert policy.resets == [2]
    batch, instructions = policy.batches[0]
    assert instructions == [task.instruction] * 2
    assert batch["agentview_rgb"].shape == (2, 32, 32, 3) and batch["agentview_rgb"].dtype == np.uint8
    assert batch["env_index"].tolist() == [0, 1]

    # No images needed: nothing renders at all.
    calls.clear()
    ev.evaluate(ConstantPolicy(chunk=4, needs_images=False), [task], 1, n_envs=1, config=CFG,
                max_steps=12, progress=False)
    assert calls == []


def test_history_stacks_consecutive_frames_rendering_only_those(monkeypatch):
    calls = count_observe_calls(monkeypatch)
    policy = ConstantPolicy(action=(1, 0, 0, 0, 0), chunk=4)   # move +x every step
    task = get_suite("spatial")[0]
    ev.evaluate(policy, [task], 1, n_envs=1, config=CFG, max_steps=12, history=2, progress=False)
    # Renders: request at 0; at 3 and 4 (history of the request at 4); at 7 and 8.
    assert len(calls) == 5
    first, second = policy.batches[0][0], policy.batches[1][0]
    assert first["agentview_rgb"].shape == (1, 2, 32, 32, 3)
    np.testing.assert_array_equal(first["ee_pos"][0, 0], first["ee_pos"][0, 1])   # padded with the first
    env = make_env(task, CFG)
    env.render_observations = False
    env.reset(seed=0)
    trajectory = [env.step(policy.action).observation["ee_pos"] for _ in range(4)]
    env.close()
    np.testing.assert_array_equal(second["ee_pos"][0], np.stack(trajectory[2:4]))   # steps 3 and 4


def test_restore_from_subtask_start_state():
    task = long_task()
    starts = ev.subtask_start_states(task, [3], CFG)
    assert [s.subtask_start for s in starts] == list(range(len(task.plan)))
    mid = starts[1]
    # The first observation the policy sees is the restored state's.
    env = make_env(task, CFG)
    env.reset(seed=mid.seed)
    env.set_state(mid.state)
    expected_ee = env.observe()["ee_pos"]
    env.close()
    probe = ConstantPolicy(needs_images=False)
    ev.evaluate(probe, init_states=[mid], config=CFG, max_steps=1, progress=False)
    np.testing.assert_array_equal(probe.batches[0][0]["ee_pos"][0], expected_ee)

    # The expert finishes the remaining subtasks from there, in fewer steps than a full episode.
    full = ev.evaluate(ev.ExpertPolicy(), [task], 1, seed=3, config=CFG, progress=False)[0]
    rest = ev.evaluate(ev.ExpertPolicy(), init_states=[(task.name, mid.state, 1, 3)], config=CFG,
                       progress=False)[0]
    assert rest.success and rest.subtask_start == 1
    assert rest.n_subtasks == rest.subtasks_completed == len(task.plan) - 1
    assert rest.length < full.length
    # until="subtask": success as soon as the starting subtask is done.
    first = ev.evaluate(ev.ExpertPolicy(), init_states=[starts[0]], until="subtask", config=CFG,
                        progress=False)[0]
    assert first.success and (first.n_subtasks, first.subtasks_completed) == (1, 1)
    assert first.length < full.length
    frame = ev.episodes_frame([first, rest])
    assert frame.to_dict("records") == [dataclasses.asdict(first), dataclasses.asdict(rest)]


def test_bad_inputs_give_clear_errors():
    task = get_suite("spatial")[0]
    with pytest.raises(UnknownTaskError):
        ev.evaluate(ConstantPolicy(), ["spatial/no_such_task"], 1, progress=False)

    def wrong_shape(batch_obs, instructions):
        return np.zeros((len(instructions), 5), np.float32)

    with pytest.raises(ValueError, match=r"shape \(1, 5\).*expected \[1, chunk >= 1, 5\]"):
        ev.evaluate(wrong_shape, [task], 1, config=CFG, max_steps=3, progress=False)
    state = ev.InitState(task.name, np.zeros(3), 0)
    with pytest.raises(ValueError, match="not both"):
        ev.evaluate(ConstantPolicy(), [task], 1, init_states=[state], progress=False)
    with pytest.raises(ValueError, match="state has shape"):
        ev.evaluate(ConstantPolicy(), init_states=[state], config=CFG, progress=False)
    with pytest.raises(ValueError, match="until"):
        ev.evaluate(ConstantPolicy(), [task], 1, until="forever", progress=False)
    with pytest.raises(ValueError, match="episodes_per_task"):
        ev.evaluate(ConstantPolicy(), [task], 0, progress=False)


def test_envs_are_reused_across_waves_and_closed(monkeypatch):
    built, closed = [], []
    real_make_env = ev.make_env

    def make_env_counting(task, config):
        env = real_make_env(task, config)
        real_close = env.close
        env.close = lambda: (closed.append(env), real_close())
        built.append(env)
        return env

    monkeypatch.setattr(ev, "make_env", make_env_counting)
    tasks = get_suite("goal")[:3]
    results = ev.evaluate(ConstantPolicy(needs_images=False), tasks, 3, n_envs=4, config=CFG, max_steps=2,
                          progress=False)
    assert [r.seed for r in results] == [0, 1, 2] * 3
    # Waves [t0 t0 t0 t1] [t1 t1 t2 t2] [t2]: at most as many envs per task as it runs at once.
    assert len(built) == 3 + 2 + 2
    assert sorted(map(id, closed)) == sorted(map(id, built))
