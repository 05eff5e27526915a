"""A trained run in the bottleneck study (paper Table 4): DCS and IFS per task, and the hook into its record.

    policy = load_run("runs/quick/runs/<config hash>").policy()
    scores = bottleneck_scores(policy, get_suite("long")[:2], seeds=[10000, 10001])   # one row per task

For each task the scripted expert runs from each seed and every subtask start becomes a reset point
(evaluate/bottleneck.py, which also defines a correct plan). At each reset point:
    DCS  the model is shown the start state and its plans are judged (the fraction judged correct);
    IFS  one closed-loop episode from that state with until="subtask" (the fraction that completes it).
Who gets what:
    I-E  DCS from its generated plans, IFS executing with its own pipeline (it plans as it acts);
    H    DCS from its high level's plans, IFS with ground-truth plans fed to its low level: at each chunk
         request the labels of the expert's step j into the subtask, j = the steps the episode has executed
         (held at the expert's last step of the subtask once the episode outlasts it);
    I-I  DCS from its planning heads run at the start state (they only train: nothing acts on them), as
         Table 4 scores I-I; no IFS (Table 4's "--"): NaN with zero counts;
    A, DP  no planning heads: BottleneckError.
Columns: task, subtasks (reset points), plans_correct, dcs, dcs_<plan> per representation (a model with
several is correct when all are), executed, ifs.

Records. A spec with `extra={"bottleneck": {"seeds": n}}` (spec.BottleneckSettings: n start-state seeds from
the evaluation seeds on; refused for a paradigm without planning heads; part of the record's config hash, but
not of what the run trains: spec.training_spec drops it, so the study scores the model its plain twin trained,
notebook 01's) gets each task's dcs, ifs and their counts in TaskResult.metrics, where findings 8 and 9 read
them (`with_bottleneck_scores`, called by runner.run_spec, with the run's own policy and its options).
"""
import numpy as np
import pandas as pd
import torch

from vlaos_core.data.annotate import AnnotationConfig
from vlaos_core.evaluate.bottleneck import BottleneckError, plan_verdicts, subtask_references
from vlaos_core.evaluate.policy import Policy
from vlaos_core.evaluate.rollouts import evaluate
from vlaos_core.experiment.results import TaskResult
from vlaos_core.sim import EnvConfig, get_task, make_env
from vlaos_core.spec import PARADIGM_PARTS, PLANNING_PARADIGMS, REPRESENTATIONS, RunSpec

ACTS_ON_PLANS = tuple(k for k, p in PARADIGM_PARTS.items() if p.acts_on_plans)   # actions follow their plans: IFS
COUNTS = ("subtasks", "plans_correct", "executed")


def with_bottleneck_scores(task_results: list[TaskResult], policy: Policy, spec: RunSpec, tasks, config: EnvConfig,
                           seed: int, n_envs: int = 8) -> list[TaskResult]:
    """The run's task results with dcs / ifs and their counts added to each task's metrics (no-op without
    extra.bottleneck); `policy` is the trained run's, `seed` the first start-state seed."""
    if spec.extra.bottleneck is None:
        return task_results
    seeds = range(seed, seed + spec.extra.bottleneck.seeds)
    scores = bottleneck_scores(policy, tasks, seeds, config, spec.eval_max_steps, n_envs)
    scored = {row["task"]: {k: v for k, v in row.items() if k != "task" and pd.notna(v)}   # I-I: no ifs ("--")
              for row in scores.to_dict("records")}
    return [TaskResult(r.task, r.episodes, r.successes, {**r.metrics, **scored[r.task]}) for r in task_results]


def bottleneck_scores(policy: Policy, tasks, seeds, config: EnvConfig | None = None, max_steps: int | None = None,
                      n_envs: int = 8, progress: bool = False) -> pd.DataFrame:
    """DCS and IFS of a trained model behind `policy` on each task, with the counts behind them (module
    docstring). BottleneckError for a model without planning heads or a single-subtask task."""
    cfg = policy.model.cfg
    plans = tuple(getattr(cfg, "plans", ()))
    if not plans:
        raise BottleneckError(f"paradigm {cfg.paradigm} has no planning heads, so no plan to score; the bottleneck "
                              f"study expects a model with planning heads {PLANNING_PARADIGMS}")
    config = config or EnvConfig(image_size=cfg.image_size, point_cloud=getattr(cfg, "point_cloud", 0))
    annotation = AnnotationConfig(P=cfg.loc_grid)
    rows = []
    for task in [get_task(t) if isinstance(t, str) else t for t in tasks]:
        references = subtask_references(task, seeds, config, annotation)
        if not references:
            raise BottleneckError(f"{task.name}: the scripted expert solved none of the seeds {list(seeds)}; "
                                  "expected start states from at least one")
        verdicts = pd.DataFrame([plan_verdicts(plans, reference, cfg.loc_grid) for plans, reference
                                 in zip(plans_at_starts(policy, references, config), references)])
        correct = verdicts.all(axis=1)
        row = {"task": task.name, "subtasks": len(references), "plans_correct": int(correct.sum()),
               "dcs": float(correct.mean()), **{f"dcs_{plan}": float(verdicts[plan].mean()) for plan in plans},
               "executed": 0, "ifs": np.nan}   # I-I: Table 4's "--"
        if cfg.paradigm in ACTS_ON_PLANS:
            actor = GroundTruthPlans(policy, references, n_envs) if PARADIGM_PARTS[cfg.paradigm].hierarchical \
                else policy
            episodes = evaluate(actor, init_states=[r.init for r in references], n_envs=n_envs, config=config,
                                max_steps=max_steps, history=cfg.n_hist, until="subtask", progress=progress)
            row["executed"] = sum(e.success for e in episodes)
            row["ifs"] = row["executed"] / len(episodes)
        rows.append(row)
    return pd.DataFrame(rows)


def start_observations(references, config: EnvConfig, n_hist: int) -> dict:
    """The observations at each reference's start state, stacked as the evaluator does ([n, n_hist, ...], the
    one frame repeated as before an episode has a history)."""
    env = make_env(references[0].init.task, config)
    try:
        observed = []
        for reference in references:
            env.reset(seed=reference.init.seed)   # re-applies the seed's perturbations before the state
            env.set_state(reference.init.state)
            observed.append(env.observe())
    finally:
        env.close()
    return {key: np.stack([np.stack([o[key]] * n_hist) for o in observed]) for key in observed[0]}


def plans_at_starts(policy: Policy, references, config: EnvConfig) -> list[dict]:
    """The model's plans at each reference's start state (Policy.last_plans' form), from one call on all."""
    policy.reset(len(references))
    instructions = [get_task(r.init.task).instruction for r in references]
    observations = start_observations(references, config, policy.model.cfg.n_hist)
    if PARADIGM_PARTS[policy.model.cfg.paradigm].acts_on_plans:
        policy(observations, instructions)   # the plans it acts on
    else:
        policy.plan(observations, instructions)   # I-I: its heads asked for a plan, no action taken
    return [policy.last_plans(row) for row in range(len(references))]


def table4_frame(table: pd.DataFrame) -> pd.DataFrame:
    """Table 4 from the results table: per paradigm and planning set, DCS and IFS pooled over the runs' tasks
    and seeds (correct / reset points, with both counts); I-I's IFS reads NaN, the "--"."""
    scored = table.reindex(columns=["paradigm", "plans", *COUNTS])   # a table without the study: all NaN
    scored[list(COUNTS)] = scored[list(COUNTS)].apply(pd.to_numeric, errors="coerce")
    pooled = scored.groupby(["paradigm", "plans"], sort=False)[list(COUNTS)].sum(min_count=1).reset_index()
    ifs = (pooled["executed"] / pooled["subtasks"]).where(pooled["paradigm"].isin(ACTS_ON_PLANS))   # I-I: "--"
    return pooled.assign(dcs=pooled["plans_correct"] / pooled["subtasks"], ifs=ifs)


class GroundTruthPlans:
    """H's low level driven by the expert's plans instead of its high level's, behind the evaluator's protocol.

    Episode order is the init states' order, so batch row i of wave w is reference w * n_envs + i; each
    chunk request gets the labels of the expert's step j into the subtask, j = steps executed so far."""

    def __init__(self, policy: Policy, references, n_envs: int):
        self.policy, self.references, self.n_envs = policy, references, n_envs
        self.wave = -1

    def reset(self, n: int):
        self.wave += 1
        self.steps = [0] * n
        self.policy.reset(n)

    def __call__(self, batch_obs: dict, instructions: list[str]) -> np.ndarray:
        rows = batch_obs["env_index"].tolist()
        labels = []
        for i in rows:
            reference = self.references[self.wave * self.n_envs + i]
            labels.append((reference, min(self.steps[i], len(reference.language) - 1)))
        actions = self.policy(batch_obs, instructions, plans=self.plans(labels))
        for i in rows:
            self.steps[i] += actions.shape[1]
        return actions

    def plans(self, labels) -> dict:
        """The labels in generate_plans' form, on the policy's device."""
        tokenizer, device, out = self.policy.tokenizer, self.policy.device, {}
        for plan in self.policy.model.cfg.plans:
            if REPRESENTATIONS[plan].image:   # the subtask's goal frame
                goals = np.stack([reference.goal[j] for reference, j in labels])
                out[plan] = torch.from_numpy(goals).permute(0, 3, 1, 2).float().div(255).to(device)
            else:
                texts = [getattr(reference, REPRESENTATIONS[plan].annotation)[j] for reference, j in labels]
                out[plan] = tuple(t.to(device) for t in tokenizer.encode_batch(texts))
        return out
