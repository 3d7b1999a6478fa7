"""Datasets: synthetic scene generators and readers for the layouts users have."""
