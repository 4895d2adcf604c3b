"""How labelling picks its trials and how training caps the cases per image (no simulator needed)."""

import numpy as np

from dlrobo_grasp import dataset as gd
from dlrobo_grasp.training import Cases


def test_trials_are_distinct_spread_over_the_search_space_and_two_in_three_look_like_grasps():
    mask = np.zeros((200, 300), bool)
    mask[80:120, 50:250] = True  # a bar 200 px long, 40 px high
    xs, ys = np.meshgrid(np.arange(55, 250, 10) + 0.5, np.arange(85, 120, 10) + 0.5)
    rows = np.array([[x, y, a, o, 20] for x, y in zip(xs.ravel(), ys.ravel(), strict=True)
                     for a in np.radians([15, 90]) for o in (30, 60)], float)  # fmt: skip
    axis = np.stack([np.cos(rows[:, 2]), np.sin(rows[:, 2])], 1) * rows[:, 3:4] / 2

    def on(p):
        return mask[p[:, 1].astype(int).clip(0, 199), p[:, 0].astype(int).clip(0, 299)]

    looks = on(rows[:, :2]) & ~on(rows[:, :2] - axis) & ~on(rows[:, :2] + axis)
    assert 0 < looks.sum() < len(rows) / 2
    order = gd.trial_order(rows, mask, np.random.default_rng(0))
    assert len(order) == min(gd.MAX_TRIALS, len(rows)) and len(set(order.tolist())) == len(order)
    first = order[:60]
    assert abs(looks[first].mean() - 2 / 3) < 0.1  # interleaved: two guided, one from anywhere
    assert np.ptp(rows[first, 0]) > 150  # spread along the whole bar, not grown around one success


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
