"""Network definitions that every stage (train, quantize, export) builds from plain data."""
