"""Hardware models: the cores the integer graphs run on, their memories and schedules."""
