"""Run specs, scale presets, the runner, executors and result storage."""
