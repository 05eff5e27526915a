"""Closed-loop evaluation: a policy drives N tabletop environments in lockstep.

Episodes and seeds. For every task, episode i starts from `env.reset(seed=seed + i)`. Two models evaluated
with the same `seed` and `episodes_per_task` therefore meet identical initial states (and identical seeded
perturbations), which is what paired comparisons between variants need.

Waves. The episode list is cut into waves of `n_envs`; the episodes of a wave start together and the wave
ends when its last episode ends. Within a wave, batch row `env_index` always means the same environment,
so a stateful policy can keep per-environment state between calls.

Policy protocol. `policy(batch_obs, instructions) -> np.ndarray [n, chunk, 5]`, where `batch_obs` holds the
observation keys of the environment (sim/env.py) stacked over the n environments that need a new chunk
(shape [n, ...], or
[n, history, ...] with `history=h`), plus `env_index` int64 [n] (each row's place in the wave), and
`instructions` are their task instructions. Optional attributes:
  - `reset(n)`: called at the start of each wave (n = the wave's size);
  - `needs_images` (default True): False skips rendering altogether;
  - `bind_envs(envs)`: called before `reset` with the wave's environments; only privileged policies
    (the scripted expert) use it.
Each chunk is executed open loop from a per-environment queue (LeRobot style); a new chunk is requested
only when the queue is empty. Rendering is off (`env.render_observations = False`) except for the
observations the policy will see: the one at a chunk request and, with `history=h`, the h-1 before it
(consecutive control steps, as in training). Until h observations exist the oldest one is repeated.

Restoring a saved state (the bottleneck study's DCS / IFS: "start at subtask k"). `init_states` replaces
`tasks`: each `InitState(task, state, subtask_start, seed)` runs one episode that resets with the seed the
state was recorded under (re-applying its seeded perturbations) and then `env.set_state(state)`. Success is
then judged on the remaining subtasks: with `until="task"` the episode succeeds when the whole task is done
(subtasks subtask_start..end); with `until="subtask"` it succeeds, and ends, as soon as subtask
`subtask_start` is completed (the per-subtask execution success S of the paper's IFS; from a fresh reset
that is subtask 0). `subtasks_completed` and `n_subtasks` count only the subtasks this episode was asked to
do. `subtask_start_states` records such states from the scripted expert.

Step budget. An episode ends at success, at `max_steps` control steps of this evaluation (if given), or
when the environment truncates at `task.max_steps`, whichever comes first. The environment's step counter
is part of a saved state, so a restored episode keeps the budget the original episode had left (each
subtask has its own budget of about twice what the expert needs, so that is a fair share).
"""
import sys
from collections import Counter, deque
from dataclasses import asdict, dataclass, fields

import dm_env
import numpy as np
import pandas as pd
from tqdm import tqdm

from vlaos_core.sim import EnvConfig, Task, get_task, make_env, make_expert

UNTIL = ("task", "subtask")


@dataclass(frozen=True)
class EpisodeResult:
    task: str
    seed: int
    success: bool
    length: int               # control steps executed
    subtasks_completed: int   # of the subtasks this episode was asked to do
    n_subtasks: int
    subtask_start: int = 0    # index of the first subtask (0 unless started from an InitState)
    failure: str = ""         # why the episode ended early, if it did (the env's `failure`: an unstable simulation)


@dataclass(frozen=True)
class InitState:
    task: str                 # task name
    state: np.ndarray         # env.get_state() at the moment the episode should start
    subtask_start: int        # subtasks already completed in that state
    seed: int = 0             # seed of the episode the state was recorded in


@dataclass(frozen=True)
class _Episode:
    task: Task
    seed: int
    init: InitState | None


class ExpertPolicy:
    """The scripted expert behind the policy protocol (chunk 1): the evaluator's reference, success ~1."""

    needs_images = False

    def __init__(self):
        self.experts = []

    def bind_envs(self, envs):
        self.experts = [make_expert(env) for env in envs]   # fresh experts: nothing left from a last wave

    def __call__(self, batch_obs: dict, instructions: list[str]) -> np.ndarray:
        actions = []
        for row, i in enumerate(batch_obs["env_index"]):
            obs = {key: value[row] for key, value in batch_obs.items() if key != "env_index"}
            actions.append(self.experts[i].act(dm_env.transition(reward=0.0, observation=obs)))
        return np.stack(actions)[:, None, :]


def subtask_start_states(task: Task | str, seeds, config: EnvConfig | None = None) -> list[InitState]:
    """Run the scripted expert and keep the state at the start of every subtask (the DCS / IFS reset points).

    Returns, per seed, one InitState per subtask the expert reached (subtask_start 0, 1, ...). A step that
    completes two subtasks at once gives no start to the first of them: no state has it begun but not done.
    """
    task = get_task(task) if isinstance(task, str) else task
    env = make_env(task, config or EnvConfig())
    env.render_observations = False
    expert = make_expert(env)
    starts = []
    for seed in seeds:
        ts = env.reset(seed=int(seed))
        expert.reset()
        starts.append(InitState(task.name, env.get_state(), 0, int(seed)))
        while not ts.last():
            done_before = env.subtasks_completed()
            ts = env.step(expert.act(ts))
            done_now = env.subtasks_completed()
            if done_now > done_before and done_now < len(task.plan):
                starts.append(InitState(task.name, env.get_state(), done_now, int(seed)))
    env.close()
    return starts


def evaluate(policy, tasks=None, episodes_per_task: int = 1, *, n_envs: int = 8, seed: int = 0,
             config: EnvConfig | None = None, init_states=None, max_steps: int | None = None,
             history: int | None = None, until: str = "task", progress: bool = True,
             instructions: dict | None = None) -> list[EpisodeResult]:
    """Run `policy` in closed loop; one EpisodeResult per episode, in task order then seed order.
    `instructions` {task name: text} gives the policy another instruction than a task's own (the test of
    whether a model reads its instruction: swapped_instructions); success is still the task's."""
    episodes = _plan_episodes(tasks, episodes_per_task, seed, init_states)
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    if history is not None and history < 1:
        raise ValueError(f"history must be None or >= 1, got {history}")
    if until not in UNTIL:
        raise ValueError(f"until must be one of {UNTIL}, got {until!r}")
    config = config or EnvConfig()
    # Building an env compiles its scene (~0.2-0.5 s), so envs are kept per task across waves and closed
    # once the task has no episodes left.
    pool: dict[str, list] = {}
    left = Counter(ep.task.name for ep in episodes)
    results = []
    with tqdm(total=len(episodes), desc="evaluate", disable=not progress, file=sys.stderr) as bar:
        for first in range(0, len(episodes), n_envs):
            wave = episodes[first:first + n_envs]
            results += _run_wave(policy, wave, _envs_for(pool, wave, config), max_steps, history, until,
                                 instructions or {})
            left.subtract(ep.task.name for ep in wave)
            for name in [name for name in pool if left[name] == 0]:
                for env in pool.pop(name):
                    env.close()
            bar.update(len(wave))
            bar.set_postfix(success=f"{np.mean([r.success for r in results]):.2f}")
    return results


def swapped_instructions(tasks) -> dict:
    """{task name: the next task's instruction} (cyclic over `tasks`, at least two with different
    instructions): every episode is told another task of its suite, so a model that reads its instruction
    fails where one that ignores it keeps its rate (LIBERO-PRO's corrupted-instruction test)."""
    tasks = [get_task(t) if isinstance(t, str) else t for t in tasks]
    if len({t.instruction for t in tasks}) < 2:
        raise ValueError(f"swapped_instructions needs at least two tasks with different instructions, got "
                         f"{[t.name for t in tasks]}")
    return {t.name: tasks[(k + 1) % len(tasks)].instruction for k, t in enumerate(tasks)}


def episodes_frame(results: list[EpisodeResult]) -> pd.DataFrame:
    """One row per episode, one column per EpisodeResult field (the tidy form, e.g. for IFS per subtask)."""
    return pd.DataFrame([asdict(r) for r in results], columns=[f.name for f in fields(EpisodeResult)])


def success_table(results: list[EpisodeResult]) -> pd.DataFrame:
    """Per-task successes: columns task, episodes, successes, rate (tasks in first-seen order)."""
    if not results:
        raise ValueError("success_table needs at least one EpisodeResult")
    frame = episodes_frame(results)
    table = frame.groupby("task", sort=False)["success"].agg(episodes="count", successes="sum").reset_index()
    table["rate"] = table["successes"] / table["episodes"]
    return table


def _plan_episodes(tasks, episodes_per_task, seed, init_states) -> list[_Episode]:
    if init_states is not None:
        if tasks is not None:
            raise ValueError("pass either tasks or init_states, not both (init_states name their tasks)")
        inits = [_as_init_state(s) for s in init_states]
        if not inits:
            raise ValueError("init_states is empty; expected at least one (task, state, subtask_start[, seed])")
        return [_Episode(get_task(s.task), s.seed, s) for s in inits]
    if tasks is None:
        raise ValueError("evaluate needs tasks (Task objects or names) or init_states")
    if isinstance(tasks, (str, Task)):
        tasks = [tasks]
    if episodes_per_task < 1:
        raise ValueError(f"episodes_per_task must be >= 1, got {episodes_per_task}")
    tasks = [get_task(t) if isinstance(t, str) else t for t in tasks]
    return [_Episode(t, seed + i, None) for t in tasks for i in range(episodes_per_task)]


def _as_init_state(item) -> InitState:
    if isinstance(item, InitState):
        return item
    if not isinstance(item, (tuple, list)) or len(item) not in (3, 4):
        raise ValueError(f"an init state must be InitState or (task, state, subtask_start[, seed]); got {item!r:.80}")
    task, state, subtask_start, *rest = item
    name = task.name if isinstance(task, Task) else task
    return InitState(name, np.asarray(state, dtype=np.float64), int(subtask_start), int(rest[0]) if rest else 0)


def _envs_for(pool: dict, wave: list[_Episode], config: EnvConfig) -> list:
    """One env per episode of the wave, reusing the pool's envs of the same task before building new ones."""
    envs, used = [], Counter()
    for ep in wave:
        free = pool.setdefault(ep.task.name, [])
        if used[ep.task.name] == len(free):
            free.append(make_env(ep.task, config))
        envs.append(free[used[ep.task.name]])
        used[ep.task.name] += 1
    return envs


def _start(env, episode: _Episode) -> dm_env.TimeStep:
    ts = env.reset(seed=episode.seed)
    init = episode.init
    if init is None:
        return ts
    expected = env.get_state().shape
    if init.state.shape != expected:
        raise ValueError(f"init state for {init.task} has shape {init.state.shape}; this env's state has "
                         f"shape {expected} (was it saved with another EnvConfig or kit version?)")
    env.set_state(init.state)
    if env.subtasks_completed() != init.subtask_start:
        raise ValueError(f"init state for {init.task} says subtask_start={init.subtask_start}, but the state "
                         f"has {env.subtasks_completed()} subtasks completed")
    return dm_env.restart(env.observe())


def _run_wave(policy, wave, envs, max_steps, history, until, instructions: dict) -> list[EpisodeResult]:
    n = len(wave)
    needs_images = getattr(policy, "needs_images", True)
    for env in envs:
        env.render_observations = False
    timesteps = [_start(env, ep) for env, ep in zip(envs, wave)]
    if hasattr(policy, "bind_envs"):
        policy.bind_envs(envs)
    if hasattr(policy, "reset"):
        policy.reset(n)

    def observe(i, ts):
        return envs[i].observe() if needs_images else ts.observation

    window = history or 1
    seen = [deque([observe(i, ts)], maxlen=window) for i, ts in enumerate(timesteps)]
    queues = [deque() for _ in range(n)]
    starts = [ep.init.subtask_start if ep.init else 0 for ep in wave]
    limits = [max_steps or ep.task.max_steps for ep in wave]
    steps = [0] * n
    active = set(range(n))
    while active:
        need = sorted(i for i in active if not queues[i])
        if need:
            batch = _stack([list(seen[i]) for i in need], history)
            batch["env_index"] = np.asarray(need, dtype=np.int64)
            told = [instructions.get(wave[i].task.name, wave[i].task.instruction) for i in need]
            chunks = np.asarray(policy(batch, told), dtype=np.float32)
            width = envs[need[0]].action_spec().shape[0]   # 5 per arm
            if chunks.ndim != 3 or chunks.shape[0] != len(need) or chunks.shape[1] < 1 or chunks.shape[2] != width:
                raise ValueError(f"policy returned actions of shape {chunks.shape}; expected "
                                 f"[{len(need)}, chunk >= 1, {width}] (one chunk per environment asked)")
            if not np.isfinite(chunks).all():
                raise ValueError("policy returned non-finite actions (NaN or inf)")
            for row, i in enumerate(need):
                queues[i].extend(chunks[row])
        for i in sorted(active):
            ts = envs[i].step(queues[i].popleft())
            steps[i] += 1
            subtask_done = envs[i].subtasks_completed() > starts[i]
            if ts.last() or steps[i] >= limits[i] or (until == "subtask" and subtask_done):
                active.discard(i)
            elif len(queues[i]) < window and steps[i] + len(queues[i]) < limits[i]:
                seen[i].append(observe(i, ts))   # it falls in the history of a request still to come
    return [_result(env, ep, start, length, until) for env, ep, start, length in zip(envs, wave, starts, steps)]


def _stack(windows: list[list[dict]], history: int | None) -> dict:
    """Stack per-env observation windows into arrays [n, ...] (history None) or [n, history, ...]."""
    if history is None:
        return {key: np.stack([w[-1][key] for w in windows]) for key in windows[0][-1]}
    padded = [[w[0]] * (history - len(w)) + w for w in windows]
    return {key: np.stack([np.stack([o[key] for o in w]) for w in padded]) for key in windows[0][-1]}


def _result(env, episode: _Episode, start: int, length: int, until: str) -> EpisodeResult:
    done = env.subtasks_completed() - start
    if until == "subtask":
        return EpisodeResult(episode.task.name, episode.seed, done >= 1, length, min(done, 1), 1, start,
                             env.failure)
    return EpisodeResult(episode.task.name, episode.seed, bool(env.success()), length, done,
                         len(episode.task.plan) - start, start, env.failure)
