"""Continual-learning metrics (the paper's Tables 5-6): forward transfer, negative backward transfer, area under
the success curve, from the success matrix of a sequential fine-tuning run.

c[i, j, e] is the success on task j after e epochs on task i (e = 0 is before any update on task i), for the
tasks seen so far (j <= i; later entries are NaN). On its own task the curve is held at its best after the
first epoch that reaches it (the best checkpoint is kept and carried forward), so
    c[k, k]  = max_e c[k, k, e]                                   the task's learned success
    M[t, k]  = c[t, k, e*_t], e*_t the first epoch at the best of c[t, t, :]   success on k after learning t
    FWT_k = mean_e c[k, k, e] (held curve)
    NBT_k = 1 / (K - k) * sum_{t > k} (c[k, k] - M[t, k])         k = 1..K - 1 (the last task has no later task)
    AUC_k = 1 / (K - k + 1) * (FWT_k + sum_{t > k} M[t, k])       k = 1..K
each averaged over k, with the paper's 1-based k: its denominators are then the number of later tasks (NBT)
and that number plus one (AUC). LIBERO's notebook (0-based k) has the same denominators, but counts the last
task's NBT as 0 in the mean over all K tasks: `nbt_libero`.
"""
import numpy as np


def held_curve(curve) -> np.ndarray:
    """A task's own success curve over the evaluation points, held at its best after it first reaches it."""
    curve = np.asarray(curve, dtype=float)
    best = int(np.argmax(curve))
    return np.concatenate([curve[:best], np.full(len(curve) - best, curve[best])])


def continual_metrics(c) -> dict:
    """FWT, NBT, AUC (and LIBERO's NBT) of a success matrix c [K, K, E + 1]; also M [K, K] and per-task values."""
    c = np.asarray(c, dtype=float)
    if c.ndim != 3 or c.shape[0] != c.shape[1] or c.shape[0] < 1 or c.shape[2] < 1:
        raise ValueError(f"success matrix of shape {list(c.shape)}; expected [K, K, E + 1] (c[i, j, e]: task j "
                         "after e epochs on task i)")
    k_tasks = c.shape[0]
    seen = np.tril(np.ones((k_tasks, k_tasks), dtype=bool))[:, :, None].repeat(c.shape[2], axis=2)
    if not np.isfinite(c[seen]).all() or (c[seen] < 0).any() or (c[seen] > 1).any():
        raise ValueError("success matrix entries c[i, j, e] with j <= i must be rates in [0, 1]")
    best_epoch = [int(np.argmax(c[t, t])) for t in range(k_tasks)]
    M = np.array([[c[t, k, best_epoch[t]] if k <= t else np.nan for k in range(k_tasks)] for t in range(k_tasks)])
    fwt = np.array([held_curve(c[k, k]).mean() for k in range(k_tasks)])
    learned = np.diag(M)
    nbt = np.array([np.mean(learned[k] - M[k + 1:, k]) if k < k_tasks - 1 else np.nan for k in range(k_tasks)])
    auc = np.array([(fwt[k] + M[k + 1:, k].sum()) / (k_tasks - k) for k in range(k_tasks)])
    return {"fwt": float(fwt.mean()),
            "nbt": float(np.nanmean(nbt)) if k_tasks > 1 else float("nan"),
            "auc": float(auc.mean()),
            "nbt_libero": float(np.nan_to_num(nbt, nan=0.0).mean()),
            "matrix": M, "per_task": {"fwt": fwt, "nbt": nbt, "auc": auc, "best_epoch": best_epoch}}
