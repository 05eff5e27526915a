"""A trained model behind the evaluator's protocol: the adapter between the tabletop environment and a model.

Observations go in as in training (`data.dataset.observation_batch` with the run's NormStats); the predicted
chunk comes out unnormalised, and a model trained on absolute end-effector targets has them turned into the
environment's delta actions (`targets_to_deltas`, over the env's ACTION_SCALE). The model knows neither the
environment nor its action format.
"""
from collections import deque

import numpy as np
import torch
import torch.nn as nn

from vlaos_core.data.dataset import observation_batch, observation_keys
from vlaos_core.data.privileged import privileged_vector
from vlaos_core.model.vla import decode_visual_plan
from vlaos_core.sim.env import ACTION_SCALE
from vlaos_core.spec import REPRESENTATIONS, ConfigError


class Policy:
    """A trained VLA behind the evaluator's protocol, and a LeRobot-style `select_action` with an action queue.

    `policy(batch_obs, instructions) -> np.ndarray [n, k, A]` (raw action units): observations are turned
    into a batch exactly as in training (`vlaos_core.data.dataset.observation_batch` with the dataset's NormStats)
    and the predicted chunk is clipped to the training range [-1, 1] and unnormalised. `execute=k` keeps the
    first k actions of each chunk (None: all), so the policy looks again sooner. A model trained on absolute
    end-effector targets (`action_key="abs_actions"`) has them turned into the environment's delta actions:
    each target minus the previous one (the first minus the observed pose), over the env's action scale.
    `select_action(obs, instruction)` drives one environment: it keeps the last n_hist observations and a
    queue of actions, refilled with a new chunk when empty. A model that reads no image (the blind and oracle
    references: `reads_images` False) is given none, and the evaluator renders none for it; the oracle's
    privileged state is read from the environments the evaluator binds (`bind_envs`).
    """

    def __init__(self, model: nn.Module, tokenizer, stats, views=("agentview", "eye_in_hand"), device=None,
                 execute: int | None = None, action_key: str = "actions"):
        if len(views) != model.cfg.n_views:
            raise ConfigError(f"Policy views={views}: expected {model.cfg.n_views} views (VLAConfig.n_views)")
        if execute is not None and not 1 <= execute <= model.cfg.chunk:
            raise ConfigError(f"Policy execute={execute}: expected None or 1..chunk ({model.cfg.chunk})")
        if action_key not in ("actions", "abs_actions"):
            raise ConfigError(f"Policy action_key={action_key!r}: expected 'actions' or 'abs_actions'")
        dims = (len(stats.action_low), len(stats.proprio_low))
        model_dims = (model.cfg.action_dim, model.cfg.proprio_dim)
        if dims != model_dims:
            raise ConfigError(f"Policy: the norm stats are for {dims[0]}-D actions and {dims[1]}-D proprio, the model "
                              f"for {model_dims[0]}-D and {model_dims[1]}-D; expected the stats of its training data")
        self.model, self.tokenizer, self.stats, self.views = model.eval(), tokenizer, stats, tuple(views)
        self.execute, self.absolute = execute, action_key == "abs_actions"
        self.needs_images = getattr(model, "reads_images", True)
        self.observed_views = self.views if self.needs_images else ()
        self.state_names = getattr(model.cfg, "state_names", ())   # the oracle's privileged entries
        self.envs = None
        self.device = torch.device(device) if device else next(model.parameters()).device
        self.reset(1)

    def reset(self, n: int = 1):
        self.queue = deque()
        self.history = deque(maxlen=self.model.cfg.n_hist)

    def bind_envs(self, envs):
        """The evaluator's environments of a wave (batch row env_index is envs[env_index]): the oracle's state."""
        self.envs = envs

    def __call__(self, batch_obs: dict, instructions: list[str], plans: dict | None = None) -> np.ndarray:
        """plans: I-E / H only, plans to act on instead of the model's own (generate_plans' form, on its device)."""
        batch = self._batch(batch_obs, instructions)
        chunk = self.model.predict_chunk(batch) if plans is None else self.model.predict_chunk(batch, plans=plans)
        chunk = chunk.float().clamp(-1, 1).cpu().numpy()   # training targets live in [-1, 1]
        actions = np.asarray(self.stats.unnormalize_actions(chunk), dtype=np.float32)
        if self.absolute:
            pose = np.asarray(batch_obs["ee_states"])
            actions = targets_to_deltas(actions, pose[:, -1] if pose.ndim == 3 else pose)   # the newest pose
        return actions[:, :self.execute]

    def _batch(self, batch_obs: dict, instructions: list[str]) -> dict:
        batch = observation_batch(batch_obs, instructions, self.tokenizer, self.stats, self.observed_views)
        if batch["proprio"].shape[1] != self.model.cfg.n_hist:
            raise ConfigError(f"Policy: observations carry a history of {batch['proprio'].shape[1]} steps, the "
                              f"model expects n_hist={self.model.cfg.n_hist} (evaluate(..., history=n_hist))")
        if self.state_names:
            if self.envs is None or "env_index" not in batch_obs:
                raise ConfigError("Policy: the oracle reads the simulator's privileged state; expected to run in "
                                  "evaluate(), which binds the environments (bind_envs)")
            vectors = [privileged_vector(self.envs[i].privileged(), self.state_names) for i in batch_obs["env_index"]]
            batch["privileged"] = torch.from_numpy(np.stack(vectors))[:, None]
        return {k: v.to(self.device) for k, v in batch.items()}

    @torch.no_grad()
    def plan(self, batch_obs: dict, instructions: list[str]) -> None:
        """Run the planning heads on an observation batch without acting; `last_plans` reads the plans. This is
        how I-I's heads, which only train, are asked for a plan (the bottleneck study's DCS of I-I)."""
        planner = getattr(self.model, "high", self.model)
        self.model.last_plans = planner.generate_plans(planner.encode(self._batch(batch_obs, instructions)))

    def last_plans(self, row: int = 0) -> dict:
        """The plans the last predicted chunk acted on, for batch row `row`: {"L": text, "V": parse_visual_plan's
        dict, "IF": goal image uint8 [H, W, 3]} for the heads a model runs at inference (I-E, H); {} otherwise."""
        out = {}
        for plan, value in (getattr(self.model, "last_plans", None) or {}).items():
            if REPRESENTATIONS[plan].image:
                out[plan] = value[row].clamp(0, 1).mul(255).byte().permute(1, 2, 0).cpu().numpy()
                continue
            ids = [i for i, keep in zip(value[0][row].tolist(), value[1][row].tolist()) if keep]
            out[plan] = (decode_visual_plan(self.tokenizer, ids, self.model.cfg.loc_grid)
                         if REPRESENTATIONS[plan].spatial else self.tokenizer.decode(ids))
        return out

    def select_action(self, obs: dict, instruction: str) -> np.ndarray:
        """One environment's next action [A]; a new chunk is predicted only when the queue is empty."""
        self.history.append(obs)
        if not self.queue:
            window = [self.history[0]] * (self.history.maxlen - len(self.history)) + list(self.history)
            keys = observation_keys(self.observed_views, getattr(self.model.cfg, "point_cloud", 0))   # DP has none
            stacked = {k: np.stack([np.asarray(o[k]) for o in window])[None] for k in keys}
            self.queue.extend(self(stacked, [instruction])[0])
        return self.queue.popleft()


def targets_to_deltas(targets: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Absolute chunks [n, k, 5 x arms] (x, y, z, yaw targets, gripper; arm by arm) from the current pose
    [n, 4 x arms] -> the env's delta actions of the same shape in [-1, 1]: step j moves from target j-1 (the
    pose for j = 0) to target j."""
    n, k, width = targets.shape
    targets, pose = targets.reshape(n, k, width // 5, 5), pose.reshape(n, 1, width // 5, 4)
    previous = np.concatenate([pose, targets[:, :-1, :, :4]], axis=1)
    deltas = np.clip((targets[..., :4] - previous) / ACTION_SCALE, -1.0, 1.0)
    return np.concatenate([deltas, targets[..., 4:]], axis=-1).reshape(n, k, width).astype(np.float32)
