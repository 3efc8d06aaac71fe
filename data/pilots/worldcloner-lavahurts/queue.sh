#!/bin/sh
# The second core's queue of the session of 2026-12-24 (second). Finished runs are skipped, so it resumes.
# 1. LavaHurts diagnosis: the whole 500k post-novelty steps of the shipped runs, PPO's seeds 0-9 (~3 CPU-min each);
# 2. the counterfactual: PPO with raw (unnormalised) advantages from the injection on, seeds 0-4;
# 3. chapter 6's DoorKeyChange budget: chapter 3's PPO on the DoorKey-6x6 source, seeds 0-9 (data/pilots/ppo-doorkey-budget);
# 4. LavaHurts diagnosis of the real-data ablation, seeds 0-4 (~21 CPU-min each: its rules learn on every real step).
cd "$(dirname "$0")/../../.."
while pgrep -f "worldcloner-lavahurts/diagnose.py" > /dev/null; do sleep 10; done  # the previous queue's last run
D=data/pilots/worldcloner-lavahurts
for seed in 0 1 2 3 4 5 6 7 8 9; do
  [ -f "$D/runs/ppo-s$seed.json" ] || PYTHONPATH=$PWD .venv/bin/python $D/diagnose.py ppo "$seed" --post 500000
done
for seed in 0 1 2 3 4; do
  [ -f "$D/runs/ppo-raw-advantages-s$seed.json" ] || \
    PYTHONPATH=$PWD .venv/bin/python $D/diagnose.py ppo "$seed" --post 500000 --raw-advantages
done
PYTHONPATH=$PWD .venv/bin/python data/pilots/ppo-doorkey-budget/pilot.py >> data/pilots/ppo-doorkey-budget/pilot.log 2>&1
for seed in 0 1 2 3 4; do
  [ -f "$D/runs/worldcloner-real-s$seed.json" ] || \
    PYTHONPATH=$PWD .venv/bin/python $D/diagnose.py worldcloner-real "$seed" --post 500000
done
