"""Scoring trained models on images (above the models and the data)."""
