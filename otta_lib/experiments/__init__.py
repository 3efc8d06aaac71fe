"""Run specs, scale presets, the runner, executors and result storage.

:data:`EXPERIMENT_NAMES` lists the sweeps of :data:`otta_lib.experiments.presets.EXPERIMENTS` without importing
them (the presets import torch; the CLI's help should not).
"""

EXPERIMENT_NAMES = ("novgrid", "exploration", "dops", "worldcloner", "exploration-calibration")
# Studies whose runs are chains of phases, each starting from the last one's checkpoint (chapter 7: pre-training,
# then source -> adapt -> return), so not one RunSpec -> one run table: ``otta run`` hands them to their own module.
PROTOCOL_NAMES = ("cbwm",)
