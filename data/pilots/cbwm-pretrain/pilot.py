"""Chapter 7's pre-training pilot (issue 37): how many world-model updates M0 needs, and whether the source
phase learns T1 from a converged M0.

The protocol pilot (``data/pilots/cbwm-protocol``) stopped pre-training after small's 3 epochs (123 updates) with
the validation loss still falling steeply, and then no online phase saw a reward. This pilot runs the same
dataset (small's, seed 0) through 60 epochs of pre-training, validated once per epoch (the curve shows where the
validation loss flattens and whether the reward head learns to predict the rewarded steps), then small's source
phase on T1 (SpatialScene, 10k env steps) from that M0. Run from the repository root::

    PYTHONPATH=$PWD python data/pilots/cbwm-pretrain/pilot.py

It resumes: a finished phase (its manifest) is skipped. ``pilot.log`` is the log.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import torch

from otta_lib.experiments import cbwm

HERE = Path(__file__).resolve().parent
EPOCHS = 60
VARIANT, SEED = "dreamerv3", 0


def config() -> cbwm.ProtocolConfig:
    """small's protocol with 60 epochs of pre-training, validated once per epoch."""
    small = cbwm.protocol("small")
    return dataclasses.replace(small, pretrain=dataclasses.replace(small.pretrain, epochs=EPOCHS,
                                                                   validations_per_epoch=1))


def main() -> int:
    torch.set_num_threads(1)
    log_file = (HERE / "pilot.log").open("a")

    def log(line):
        print(line, file=log_file, flush=True)
        print(line, flush=True)

    protocol = cbwm.Protocol(config(), HERE / "runs", log=log)
    data = protocol.dataset(SEED)
    protocol.pretrain(SEED, VARIANT, data)
    protocol.online(SEED, VARIANT, protocol.config.pairs[0], "source", data)
    return 0


if __name__ == "__main__":
    sys.exit(main())
