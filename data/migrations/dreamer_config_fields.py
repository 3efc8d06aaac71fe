"""Migration of shipped DreamerV2 manifests to the configuration record of 58c38d8, eb71b1d and the DOPS commit.

58c38d8 added two DreamerConfig fields, ``initial_state`` and ``imagine_continue``, eb71b1d the family's
``options`` (a variant's own agent_kwargs), and DOPS ``critic_loss`` ("nll" is the loss every run had); every shipped DreamerV2 run was made before (at 5654948) by code whose
behaviour those fields' V2 values ("zeros", "mean", no options) reproduce bit for bit: tests/test_agent_seam.py
holds a DreamerV2 smoke run made at 8b8748a (Dreamer code as 5654948 but comments and the continuous-action
actor path) that the current code matches exactly. Without this migration each of those manifests records an
agent configuration that its spec no longer resolves to, and a sweep (``make reproduce``) would refuse to go on
without ``--replace``, i.e. retrain 15 runs that the current code would reproduce.

For each manifest of a ``dreamerv2`` run whose ``agent_config`` lacks the new keys, and only where its recorded
configuration *plus the V2 values* equals what its spec resolves to now, it adds them, recomputes
``agent_config_hash`` and appends a line saying so to the manifest's ``migrations``. Anything else is left alone
and reported. The episode shards are not touched (their SHA-256 stays valid).

    PYTHONPATH=$PWD python data/migrations/dreamer_config_fields.py data/runs/worldcloner/small [...]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from otta_lib.experiments import storage
from otta_lib.experiments.spec import RunSpec

ADDED = {"initial_state": "zeros", "imagine_continue": "mean", "critic_loss": "nll"}
NOTE = ("agent_config gained dreamer.{fields} (the behaviour this run was made with; "
        "data/migrations/dreamer_config_fields.py)")


def migrate(path: Path) -> str:
    manifest = json.loads(path.read_text())
    if manifest.get("spec", {}).get("agent") != "dreamerv2":
        return "not a dreamerv2 run"
    recorded = manifest["agent_config"]
    missing = {key: value for key, value in ADDED.items() if key not in recorded["dreamer"]}
    if not missing and "options" in recorded:
        return "already migrated"
    migrated = {**recorded, "dreamer": {**recorded["dreamer"], **missing}, "options": recorded.get("options", {})}
    added = [f"{key}={value!r}" for key, value in missing.items()] + ([] if "options" in recorded else ["options={}"])
    now = storage.agent_config_record(RunSpec.from_dict(manifest["spec"]))
    if migrated != now:
        diff = sorted(k for k in now["dreamer"] if now["dreamer"].get(k) != migrated["dreamer"].get(k))
        return f"left alone: its configuration differs from the spec's now beyond the new fields ({diff})"
    manifest["agent_config"] = migrated
    manifest["agent_config_hash"] = storage.hash_spec(migrated)
    manifest["migrations"] = [*manifest.get("migrations", []), NOTE.format(fields=", ".join(added))]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True))
    tmp.replace(path)
    return "migrated"


if __name__ == "__main__":
    for folder in sys.argv[1:]:
        for path in sorted(Path(folder).glob("*.json")):
            print(f"{path}: {migrate(path)}")
