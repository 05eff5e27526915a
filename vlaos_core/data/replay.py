"""One task's training batches out of the whole suite's dataset, with experience replay as LIBERO's ER baseline
does it (`libero/lifelong/algos/er.py`): the batches continual learning trains on.

    samples = task_samples(suite_dataset, [task_name])
    buffer = replay_buffer(suite_dataset, earlier_task_names, per_task=1000)
    batches = TaskBatches(suite_dataset, samples, cfg_of_the_task, buffer)   # buffer None: no replay
    train(model, batches, cfg)      # each batch: B samples of the task + B replayed ones

Both the task's samples and the buffer are indices into the one dataset that holds the suite, so no frame is
loaded twice and every batch is that dataset's own (normalisation, augmentation, token widths). The buffer
keeps the first `per_task` samples (in demo order) of every earlier task, and every batch of the task is
joined by an equal-size batch drawn uniformly from it with torch's generator, so a resumed run (which
restores the generator) replays the same samples. An epoch is still one pass over the task: replay doubles
the samples per step, as LIBERO's does.
"""
import numpy as np
import torch

from vlaos_core.data.dataset import DatasetConfig, DatasetError, DemoDataset


def task_samples(dataset: DemoDataset, tasks) -> np.ndarray:
    """Sample indices of `tasks` in `dataset`, in the dataset's order."""
    missing = sorted(set(tasks) - set(dataset.tasks))
    if missing or not tasks:
        raise DatasetError(f"tasks {list(tasks)}: expected a non-empty list of tasks the dataset holds "
                           f"({dataset.tasks}); missing {missing}")
    return np.flatnonzero(np.isin(np.asarray(dataset.demo_task)[dataset.step_demo], list(tasks)))


def replay_buffer(memory: DemoDataset, tasks, per_task: int) -> np.ndarray:
    """Sample indices into `memory` (a dataset holding the earlier tasks, e.g. the whole suite's): the first
    `per_task` samples of each of `tasks`."""
    if isinstance(per_task, bool) or not isinstance(per_task, int) or per_task < 1:
        raise DatasetError(f"replay per_task={per_task!r}; expected an integer number of samples >= 1")
    if not tasks:
        raise DatasetError("replay tasks []: expected the earlier tasks whose samples the buffer keeps")
    return np.concatenate([task_samples(memory, [task])[:per_task] for task in tasks])


class TaskBatches:
    """Batches of some of `dataset`'s samples, each joined by an equal-size batch from `buffer` when given.
    Batches only (get_batch, what the trainer reads): a single item has no replay partner. `cfg` is what the
    trainer records of the data (e.g. the dataset's config restricted to the task)."""

    def __init__(self, dataset: DemoDataset, samples: np.ndarray, cfg: DatasetConfig, buffer=None):
        self.dataset, self.samples = dataset, np.asarray(samples)
        self.buffer = None if buffer is None else np.asarray(buffer)
        self.cfg, self.paths, self.stats = cfg, dataset.paths, dataset.stats   # what the trainer reads

    def __len__(self) -> int:
        return len(self.samples)

    def get_batch(self, indices) -> dict[str, torch.Tensor]:
        chosen = self.samples[np.asarray(indices)]
        if self.buffer is not None:
            drawn = self.buffer[torch.randint(len(self.buffer), (len(chosen),)).numpy()]
            chosen = np.concatenate([chosen, drawn])
        return self.dataset.get_batch(chosen)
