"""The continual-learning metrics on a success matrix worked out by hand (the paper's 1-based reading, and
LIBERO's NBT beside it), and bad matrices."""
import numpy as np
import pytest

from vlaos_core.evaluate.continual import continual_metrics, held_curve

NAN = np.nan
# c[i, j, e]: task j after e = 0, 1, 2 evaluation points of training on task i (NaN: not seen yet)
C = np.array([
    [[0.0, 0.6, 0.4], [NAN, NAN, NAN], [NAN, NAN, NAN]],
    [[0.5, 0.3, 0.1], [0.2, 0.8, 0.8], [NAN, NAN, NAN]],
    [[0.3, 0.2, 0.2], [0.7, 0.5, 0.4], [0.1, 0.3, 0.5]],
])


def test_held_curve_keeps_the_first_best():
    assert held_curve([0.0, 0.6, 0.4]).tolist() == [0.0, 0.6, 0.6]
    assert held_curve([0.2, 0.8, 0.8, 0.1]).tolist() == [0.2, 0.8, 0.8, 0.8]
    assert held_curve([0.3, 0.1, 0.5]).tolist() == [0.3, 0.1, 0.5]


def test_metrics_match_the_hand_computation():
    m = continual_metrics(C)
    # best epochs 1, 1, 2; M[t, k] is task k's success at task t's best epoch
    assert m["per_task"]["best_epoch"] == [1, 1, 2]
    assert np.allclose(m["matrix"][np.tril_indices(3)], [0.6, 0.3, 0.8, 0.2, 0.4, 0.5])
    # FWT_k = mean of the held own curve: 0.4, 0.6, 0.3
    assert m["per_task"]["fwt"] == pytest.approx([0.4, 0.6, 0.3]) and m["fwt"] == pytest.approx(1.3 / 3)
    # NBT_1 = mean(0.6 - 0.3, 0.6 - 0.2) = 0.35, NBT_2 = 0.8 - 0.4 = 0.4; the last task has none
    assert m["per_task"]["nbt"][:2] == pytest.approx([0.35, 0.4]) and np.isnan(m["per_task"]["nbt"][2])
    assert m["nbt"] == pytest.approx(0.375) and m["nbt_libero"] == pytest.approx(0.75 / 3)
    # AUC_k = (FWT_k + later successes on k) / (later tasks + 1): 0.9 / 3, 1.0 / 2, 0.3 / 1
    assert m["per_task"]["auc"] == pytest.approx([0.3, 0.5, 0.3]) and m["auc"] == pytest.approx(1.1 / 3)


def test_no_forgetting_and_a_single_task():
    perfect = np.where(np.isnan(C), np.nan, 1.0)
    m = continual_metrics(perfect)
    assert (m["fwt"], m["nbt"], m["auc"], m["nbt_libero"]) == (1.0, 0.0, 1.0, 0.0)
    one = continual_metrics([[[0.0, 0.5]]])
    assert one["fwt"] == 0.25 and np.isnan(one["nbt"]) and one["auc"] == 0.25 and one["nbt_libero"] == 0.0


@pytest.mark.parametrize("bad,match", [(np.zeros((2, 3, 2)), r"shape \[2, 3, 2\]"),
                                       (np.full((2, 2, 2), 1.5), "rates in \\[0, 1\\]"),
                                       (np.full((2, 2, 2), np.nan), "rates in \\[0, 1\\]")])
def test_bad_matrices_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        continual_metrics(bad)
