"""Experience replay for continual learning, as LIBERO's ER baseline does it (`libero/lifelong/algos/er.py`).

    buffer = replay_buffer(suite_dataset, earlier_task_names, per_task=1000)
    mixed = ReplayMix(current_task_dataset, suite_dataset, buffer, pad_id=tokenizer.pad_id)
    train(model, mixed, cfg)      # each batch: B samples of the current task + B replayed ones

The buffer keeps the first `per_task` samples (in demo order) of every earlier task, and every batch of the
current task is joined by an equal-size batch drawn uniformly from the buffer with torch's generator, so a
resumed run (which restores the generator) replays the same samples. An epoch is still one pass over the
current task: replay doubles the samples per step, as LIBERO's does.
"""
import numpy as np
import torch

from vlaos_core.data.dataset import DatasetError, DemoDataset


def replay_buffer(memory: DemoDataset, tasks, per_task: int) -> np.ndarray:
    """Sample indices into `memory` (a dataset holding the earlier tasks, e.g. the whole suite's): the first
    `per_task` samples of each of `tasks`."""
    if isinstance(per_task, bool) or not isinstance(per_task, int) or per_task < 1:
        raise DatasetError(f"replay per_task={per_task!r}; expected an integer number of samples >= 1")
    missing = sorted(set(tasks) - set(memory.tasks))
    if missing or not tasks:
        raise DatasetError(f"replay tasks {list(tasks)}: expected a non-empty list of tasks the memory holds "
                           f"({memory.tasks}); missing {missing}")
    task_of_sample = np.asarray(memory.demo_task)[memory.step_demo]
    return np.concatenate([np.flatnonzero(task_of_sample == task)[:per_task] for task in tasks])


class ReplayMix:
    """The current task's samples, each batch joined by an equal-size batch from the replay buffer. Batches
    only (get_batch, what the trainer reads): a single item has no replay partner."""

    def __init__(self, current: DemoDataset, memory: DemoDataset, buffer: np.ndarray, pad_id: int):
        if (current.cfg.plans, current.cfg.views) != (memory.cfg.plans, memory.cfg.views):
            raise DatasetError(f"the replay memory holds plans {memory.cfg.plans} and views {memory.cfg.views}, the "
                               f"current task's data {current.cfg.plans} and {current.cfg.views}; expected the same")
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


def _same_width(a: torch.Tensor, b: torch.Tensor, pad) -> tuple[torch.Tensor, torch.Tensor]:
    """Token tensors [B, L] of two datasets right-padded to one width (each dataset pads to its own longest)."""
    if a.ndim != 2 or a.shape[1] == b.shape[1] or a.dtype not in (torch.int64, torch.bool):
        return a, b
    width = max(a.shape[1], b.shape[1])
    return tuple(torch.nn.functional.pad(t, (0, width - t.shape[1]), value=pad) for t in (a, b))
