"""Chapter 7's pre-training pilot (issue 37): how many updates M0 needs, whether its reward head sees the goals,
and whether the source phase learns T1 from it -- with the world model alone pre-trained, and with the actor-critic
pre-trained beside it (the thesis's "the actor-critic is also pre-trained in this phase").

The protocol pilot (``data/pilots/cbwm-protocol``) stopped pre-training after small's 3 epochs (123 updates) with
the validation loss still falling steeply, and then no online phase saw a reward. This pilot runs the same
dataset (small's, seed 0) through 60 epochs of pre-training, validated once per epoch (the curve shows where the
validation loss flattens and whether the reward head learns to predict the rewarded steps), then small's source
phase on T1 (SpatialScene, 10k env steps) from that M0. Run from the repository root::

    PYTHONPATH=$PWD python data/pilots/cbwm-pretrain/pilot.py world-model        # into runs/
    PYTHONPATH=$PWD python data/pilots/cbwm-pretrain/pilot.py actor-critic       # into runs-actor-critic/
    PYTHONPATH=$PWD python data/pilots/cbwm-pretrain/pilot.py source-40k         # the same M0, 40k source steps

It resumes: a finished phase (its manifest) is skipped. ``pilot.log`` is the log.
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
from pathlib import Path

import torch

from otta_lib.experiments import cbwm

HERE = Path(__file__).resolve().parent
EPOCHS = 60
VARIANT, SEED = "dreamerv3", 0
#: arm -> (the run folder, PretrainConfig.actor_critic, the source phase's env steps). ``source-40k`` starts
#: from the ``actor-critic`` arm's M0 (copied: the pre-training hash does not depend on the online phases).
ARMS = {"world-model": ("runs", False, 10_000), "actor-critic": ("runs-actor-critic", True, 10_000),
        "source-40k": ("runs-source-40k", True, 40_000)}


def config(arm: str) -> cbwm.ProtocolConfig:
    """small's protocol with 60 epochs of pre-training, validated once per epoch, of the ``arm``'s networks, and
    the arm's source phase."""
    small = cbwm.protocol("small")
    return dataclasses.replace(
        small, pretrain=dataclasses.replace(small.pretrain, epochs=EPOCHS, validations_per_epoch=1,
                                            actor_critic=ARMS[arm][1]),
        online=dataclasses.replace(small.online, steps={**small.online.steps, "source": ARMS[arm][2]}))


def main(arm: str) -> int:
    if arm not in ARMS:
        raise SystemExit(f"unknown arm {arm!r}; allowed: {list(ARMS)}")
    torch.set_num_threads(1)
    log_file = (HERE / "pilot.log").open("a")

    def log(line):
        print(f"[{arm}] {line}", file=log_file, flush=True)
        print(line, flush=True)

    if arm == "source-40k" and not (HERE / ARMS[arm][0]).exists():
        shutil.copytree(HERE / ARMS["actor-critic"][0], HERE / ARMS[arm][0],
                        ignore=shutil.ignore_patterns("SpatialScene"))       # M0 and the dataset, not M1
    protocol = cbwm.Protocol(config(arm), HERE / ARMS[arm][0], log=log)
    data = protocol.dataset(SEED)
    protocol.pretrain(SEED, VARIANT, data)
    protocol.online(SEED, VARIANT, protocol.config.pairs[0], "source", data)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "actor-critic"))
