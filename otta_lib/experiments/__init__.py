"""Run specs, scale presets, the runner, executors and result storage.

:data:`EXPERIMENT_NAMES` lists the sweeps of :data:`otta_lib.experiments.presets.EXPERIMENTS` without importing
them (the presets import torch; the CLI's help should not).
"""

EXPERIMENT_NAMES = ("novgrid", "exploration", "dops", "worldcloner", "exploration-calibration")
