"""Figures of merit shared by train, eval and verify, so every stage reports them alike."""
