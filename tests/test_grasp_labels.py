"""How labelling picks its trials and how training caps the cases per image (no simulator needed)."""

import numpy as np

from dlrobo_grasp import dataset as gd
from dlrobo_grasp.training import Cases


def test_neighbours_are_one_lattice_step_and_one_angle_step_away_and_untried():
    deg = np.radians
    rows = np.array(
        [
            [100, 100, deg(15), 40, 20],  # the success
            [110, 100, deg(30), 40, 20],  # one step right, one angle step
            [110, 110, deg(15), 60, 20],  # diagonal step, other size
            [100, 100, deg(180), 40, 20],  # same place, 165 deg = -15 deg away (wrap)
            [120, 100, deg(15), 40, 20],  # two steps away
            [100, 100, deg(45), 40, 20],  # two angle steps
            [100, 110, deg(15), 40, 20],  # near, but already tried
        ]
    )
    tried = np.zeros(len(rows), bool)
    tried[[0, 6]] = True
    rng = np.random.default_rng(0)
    found = set(gd._neighbours(rows, 0, tried, rng).tolist())
    assert found == {1, 2, 3}
    assert len(gd._neighbours(np.repeat(rows[:1], 10, axis=0), 0, np.eye(10, dtype=bool)[0], rng)) == gd.NEIGHBOURS


def _cases(labels, owners):
    n = len(labels)
    return Cases(
        np.arange(n, dtype=np.float32)[:, None, None, None] * np.ones((n, 7, 24, 24), np.float32),
        np.ones((n, 7, 24, 24), np.float32),
        np.ones((n, 7), np.float32),
        np.array(labels),
        np.array(owners),
    )


def test_capped_keeps_at_most_n_per_label_and_image_and_their_rows_together():
    labels = [1] * 10 + [0] * 3 + [1] * 2
    owners = [0] * 13 + [1] * 2
    cases = _cases(labels, owners).capped(per_label=4, seed=1)
    pairs = list(zip(cases.image_of_case.tolist(), cases.labels.tolist(), strict=True))
    assert pairs.count((0, 1)) == 4 and pairs.count((0, 0)) == 3 and pairs.count((1, 1)) == 2
    # the features travel with their labels: case k's values are all k
    ids = cases.values[:, 0, 0, 0].astype(int)
    assert np.array_equal(np.array(labels)[ids], cases.labels)
    assert np.array_equal(ids, np.sort(ids))
    again = _cases(labels, owners).capped(per_label=4, seed=1)
    assert np.array_equal(again.values, cases.values)
