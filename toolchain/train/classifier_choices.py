"""The classifier loop's losses and optimizers by name (train/classifier.py runs them), without torch,
so that a recipe's schema offers them without loading the loop."""

LOSSES = ("mse", "cross_entropy")
OPTIMIZERS = ("gd", "adam")
