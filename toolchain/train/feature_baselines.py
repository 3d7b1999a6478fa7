"""Two baselines for a classifier on a few integer features, from OpenCV's `cv2.ml`.

Seed 002's threshold classifier is judged beside what a user would try first on the same
features: a decision tree (`cv2.ml.DTrees`, depth-limited, no surrogate splits) and
k-nearest neighbours (`cv2.ml.KNearest`, brute force on features scaled to unit range by the
training set's spread, as distances need comparable units). Both are deterministic.
"""

from __future__ import annotations

import cv2
import numpy as np


def _scaled(values: np.ndarray, low: np.ndarray, span: np.ndarray) -> np.ndarray:
    return ((np.asarray(values, np.float64) - low) / span).astype(np.float32)


class NearestNeighbours:
    def __init__(self, values: np.ndarray, labels: np.ndarray, k: int = 3):
        values = np.asarray(values, np.float64)
        self.low = values.min(axis=0)
        self.span = np.maximum(values.max(axis=0) - self.low, 1.0)
        self.k = k
        self.model = cv2.ml.KNearest_create()
        self.model.setDefaultK(k)
        self.model.train(_scaled(values, self.low, self.span), cv2.ml.ROW_SAMPLE,
                         np.asarray(labels, np.int32).reshape(-1, 1))

    def predict(self, values: np.ndarray) -> np.ndarray:
        _, result, _, _ = self.model.findNearest(_scaled(values, self.low, self.span), self.k)
        return result.ravel().astype(np.int64)


class DecisionTree:
    def __init__(self, values: np.ndarray, labels: np.ndarray, depth: int = 8, min_samples: int = 2):
        self.model = cv2.ml.DTrees_create()
        self.model.setMaxDepth(depth)
        self.model.setMinSampleCount(min_samples)
        self.model.setCVFolds(0)            # no pruning by cross-validation: deterministic
        self.model.setUseSurrogates(False)
        self.model.train(np.asarray(values, np.float32), cv2.ml.ROW_SAMPLE, np.asarray(labels, np.int32))

    def predict(self, values: np.ndarray) -> np.ndarray:
        _, result = self.model.predict(np.asarray(values, np.float32))
        return result.ravel().astype(np.int64)
