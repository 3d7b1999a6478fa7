"""Pre-processing that turns images into network inputs (seed 000's crack-code features)."""
