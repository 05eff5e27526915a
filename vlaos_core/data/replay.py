"""Experience replay for continual learning, as LIBERO's ER baseline does it (`libero/lifelong/algos/er.py`).

    memory = replay_buffer(DemoDataset(paths, cfg_of_earlier_tasks, tokenizer, stats), per_task=1000)
    mixed = ReplayMix(current_task_dataset, memory, pad_id=tokenizer.pad_id)
    train(model, mixed, cfg)      # each batch: B samples of the current task + B replayed ones

The buffer keeps the first `per_task` samples (in demo order) of every earlier task, and every batch of the
current task is joined by an equal-size batch drawn uniformly from the buffer with torch's generator, so a
resumed run (which restores the generator) replays the same samples. An epoch is still one pass over the
current task: replay doubles the samples per step, as LIBERO's does.
"""
import numpy as np
import torch

from vlaos_core.data.dataset import DatasetError, DemoDataset


def replay_buffer(memory: DemoDataset, per_task: int) -> np.ndarray:
    """Sample indices of `memory`'s buffer: the first `per_task` samples of each of its tasks."""
    if isinstance(per_task, bool) or not isinstance(per_task, int) or per_task < 1:
        raise DatasetError(f"replay per_task={per_task!r}; expected an integer number of samples >= 1")
    task_of_sample = np.asarray(memory.demo_task)[memory.step_demo]
    return np.concatenate([np.flatnonzero(task_of_sample == task)[:per_task] for task in memory.tasks])


class ReplayMix(torch.utils.data.Dataset):
    """The current task's samples, each batch joined by an equal-size batch from the replay buffer."""

    def __init__(self, current: DemoDataset, memory: DemoDataset, buffer: np.ndarray, pad_id: int):
        if current.cfg.plans != memory.cfg.plans or current.cfg.views != memory.cfg.views:
            raise DatasetError("the replay memory must hold the same plans and views as the current task's data")
        self.current, self.memory, self.buffer, self.pad_id = current, memory, np.asarray(buffer), pad_id
        self.cfg, self.paths, self.stats = current.cfg, current.paths, current.stats   # what the trainer reads

    def __len__(self) -> int:
        return len(self.current)

    def get_batch(self, indices) -> dict[str, torch.Tensor]:
        fresh = self.current.get_batch(indices)
        drawn = self.buffer[torch.randint(len(self.buffer), (len(fresh["actions"]),)).numpy()]
        replayed = self.memory.get_batch(drawn)
        return {key: torch.cat(_same_width(fresh[key], replayed[key], self._pad(key))) for key in fresh}

    def _pad(self, key: str):
        return self.pad_id if key.endswith("_ids") else False

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return self.current[index]


def _same_width(a: torch.Tensor, b: torch.Tensor, pad) -> tuple[torch.Tensor, torch.Tensor]:
    """Token tensors [B, L] of two datasets right-padded to one width (each dataset pads to its own longest)."""
    if a.ndim != 2 or a.shape[1] == b.shape[1] or a.dtype not in (torch.int64, torch.bool):
        return a, b
    width = max(a.shape[1], b.shape[1])
    return tuple(torch.nn.functional.pad(t, (0, width - t.shape[1]), value=pad) for t in (a, b))
