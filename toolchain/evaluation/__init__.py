"""Scoring a model on images: runs it (float or integer graph) and hands its predictions on.

This package reads images and runs models; `metrics/` below it only turns predictions and
labels into figures (accuracy, mAP), reading neither a model nor an image, so train, eval and
verify report every figure alike.
"""
