"""The cv2.ml baselines beside the threshold classifier (toolchain/train/feature_baselines.py)."""

import numpy as np

from toolchain.train.feature_baselines import DecisionTree, NearestNeighbours


def clusters(rng, n):
    centres = np.array([[10, 200, 80], [120, 40, 140], [300, 150, 40]])
    labels = rng.integers(0, 3, n)
    return centres[labels] + rng.integers(-8, 9, (n, 3)), labels


def test_one_nearest_neighbour_equals_a_literal_search():
    rng = np.random.default_rng(0)
    train, labels = clusters(rng, 60)
    test, _ = clusters(rng, 40)
    knn = NearestNeighbours(train, labels, k=1)
    low, span = train.min(axis=0), np.maximum(train.max(axis=0) - train.min(axis=0), 1)
    scaled = lambda v: (v - low) / span
    expected = [labels[int(np.argmin(((scaled(train) - scaled(t)) ** 2).sum(axis=1)))] for t in test]
    assert knn.predict(test).tolist() == expected


def test_both_separate_well_separated_classes_and_are_deterministic():
    rng = np.random.default_rng(1)
    train, labels = clusters(rng, 150)
    test, truth = clusters(rng, 100)
    for model in (NearestNeighbours(train, labels), DecisionTree(train, labels)):
        assert (model.predict(test) == truth).mean() == 1.0
    tree_a, tree_b = DecisionTree(train, labels, depth=2), DecisionTree(train, labels, depth=2)
    noisy = rng.integers(0, 300, (200, 3))
    assert tree_a.predict(noisy).tolist() == tree_b.predict(noisy).tolist()
