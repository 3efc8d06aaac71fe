"""``otta bench cbwm``'s plumbing (chapter 7's update cost against DreamerV3); its timings live in data/bench/."""

from __future__ import annotations

import json
import math

import pytest

from otta_lib.experiments.cbwm import VARIANTS, DatasetConfig


def test_cbwm_benchmark_writes_ratios_of_its_own_medians(tmp_path):
    from otta_lib.bench.cbwm import TARGET, main

    out = tmp_path / "cbwm.json"
    assert main(out=str(out), scale="smoke", updates=1, repeats=1,
                dataset=DatasetConfig(tasks=2, expert_episodes=1, random_episodes=1, max_steps=40)) == 0
    result = json.loads(out.read_text())
    assert result["targets"] == {"cbwm_full_ratio_to_dreamerv3": TARGET} and TARGET == 1.15
    assert result["meets_target"] == (result["rows"]["cbwm"]["full_ratio_to_dreamerv3"] <= TARGET)
    assert set(result["rows"]) == set(VARIANTS)
    assert result["pretrain_dataset"]["tasks"] == 2 and result["pretrain_dataset"]["steps"] > 0
    base = result["rows"]["dreamerv3"]
    for variant, row in result["rows"].items():
        for kind in ("full", "world_model"):
            median, values = row[f"{kind}_cpu_s_per_update"], row[f"{kind}_cpu_s_per_update_all"]
            assert len(values) == 1 and all(math.isfinite(v) and v > 0 for v in values)
            assert math.isfinite(median) and median > 0
            assert row[f"{kind}_ratio_to_dreamerv3"] == pytest.approx(median / base[f"{kind}_cpu_s_per_update"])
        params = row["parameters"]
        assert params["total"] == sum(v for k, v in params.items() if k != "total") > 0
        assert params["rssm"] == base["parameters"]["rssm"] and params["encoder"] == base["parameters"]["encoder"]
    assert base["parameters"]["bottleneck"] == 0 and result["rows"]["cbwm"]["parameters"]["bottleneck"] > 0
    assert result["rows"]["dreamerv3"]["full_ratio_to_dreamerv3"] == 1.0
    for variant in ("dreamerv3", "cbwm"):
        pre = result["rows"][variant]["pretrain"]
        assert pre["samples"] > 0 and pre["samples_per_cpu_s"] > 0 and pre["samples_per_wall_s"] > 0
        assert pre["samples_per_cpu_s"] == pytest.approx(pre["samples"] / pre["cpu_s"])
    assert "pretrain" not in result["rows"]["bwm"]


def test_otta_bench_knows_cbwm(monkeypatch, capsys):
    from otta_lib.bench import cbwm as bench
    from otta_lib.cli import main

    calls = []
    monkeypatch.setattr(bench, "main", lambda **kwargs: calls.append(kwargs) or 0)
    assert main(["bench", "cbwm", "--repeats", "2", "--out", "x.json"]) == 0
    assert calls == [{"out": "x.json", "repeats": 2}]
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    assert "cbwm" in capsys.readouterr().out
