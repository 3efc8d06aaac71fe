"""The pure parts of the sheeprl peer benchmark (``otta_lib.bench.dreamer_peers``): no venv, no install, no network.

The measurements themselves need the throw-away sheeprl venv and minutes of CPU; their numbers live in
data/bench/dreamer_peers.json (``make bench-peers``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from otta_lib.bench import dreamer_peers as dp


def _run(side, env, rate, params, rss, times=None):
    times = times or [1.0 / rate] * 4
    return {"side": side, "env": env, "timing": dp.summarize(times), "timed_s": times, "peak_rss_mib": rss,
            "params": {"total": params}, "versions": {"torch": "2.13.0+cpu", "side": side}}


def test_summarize_rate_is_updates_over_total_time():
    s = dp.summarize([1.0, 2.0, 3.0, 2.0])
    assert s["updates"] == 4 and s["seconds"] == pytest.approx(8.0)
    assert s["steps_per_s"] == pytest.approx(0.5)
    assert s["median_s"] == pytest.approx(2.0) and s["min_s"] == 1.0 and s["max_s"] == 3.0
    assert dp.summarize([3.0, 1.0, 2.0])["median_s"] == 2.0
    with pytest.raises(ValueError):
        dp.summarize([])


def test_summarize_adds_cpu_rates_when_given():
    s = dp.summarize([1.0, 1.0], [1.5, 2.5])
    assert s["steps_per_cpu_s"] == pytest.approx(0.5) and s["median_cpu_s"] == pytest.approx(2.0)
    assert "steps_per_cpu_s" not in dp.summarize([1.0])
    with pytest.raises(ValueError):
        dp.summarize([1.0, 1.0], [1.0])


def test_assemble_compares_cpu_rates_when_both_sides_have_them():
    ours = _run("ours", "dummy", 0.5, 10, 1.0)
    peer = _run("peer", "dummy", 0.25, 10, 1.0)
    ours["timed_cpu_s"], peer["timed_cpu_s"] = [3.0] * 4, [6.0] * 4
    entry = dp.assemble([ours, peer], machine={}, peer_install={}, settings={}, notes=[])["results"]["dummy"]
    assert entry["ours"]["steps_per_cpu_s"] == pytest.approx(1 / 3)
    assert entry["cpu_ratio_ours_over_peer"] == pytest.approx(2.0)


def test_schedule_alternates_sides_per_env():
    order = dp.schedule(("dummy", "cartpole"), 2)
    assert order == [("dummy", "ours"), ("dummy", "peer"), ("dummy", "peer"), ("dummy", "ours"),
                     ("cartpole", "ours"), ("cartpole", "peer"), ("cartpole", "peer"), ("cartpole", "ours")]
    assert dp.schedule(("dummy",), 1) == [("dummy", "ours"), ("dummy", "peer")]
    assert dp.schedule(("dummy", "cartpole"), 1) == [("dummy", "ours"), ("dummy", "peer"), ("cartpole", "peer"),
                                                      ("cartpole", "ours")]
    for bad in (0, -1, True, 1.5):
        with pytest.raises(ValueError):
            dp.schedule(("dummy",), bad)


def test_assemble_pools_runs_and_computes_ratios():
    runs = [_run("ours", "dummy", 0.5, 3_160_331, 800.0), _run("peer", "dummy", 0.25, 3_160_587, 1000.0),
            _run("peer", "dummy", 0.25, 3_160_587, 1100.0), _run("ours", "dummy", 0.5, 3_160_331, 850.0)]
    out = dp.assemble(runs, machine={"nproc": 2}, peer_install={"reused": True}, settings={"threads": 2},
                      notes=["n"])
    entry = out["results"]["dummy"]
    assert entry["ours"]["steps_per_s"] == pytest.approx(0.5)
    assert entry["peer"]["steps_per_s"] == pytest.approx(0.25)
    assert entry["ratio_ours_over_peer"] == pytest.approx(2.0)
    assert entry["median_ratio_ours_over_peer"] == pytest.approx(2.0)
    assert entry["ours"]["runs"] == 2 and entry["ours"]["updates"] == 8
    assert entry["peer"]["peak_rss_mib"] == 1100.0          # the worst of the runs
    assert entry["params_ratio_ours_over_peer"] == pytest.approx(3_160_331 / 3_160_587)
    assert out["params"] == {"dummy": {"ours": 3_160_331, "peer": 3_160_587}}
    assert out["versions"]["peer"]["side"] == "peer" and out["versions"]["ours"]["side"] == "ours"
    assert out["machine"] == {"nproc": 2} and out["measurements"] == runs
    json.loads(dp.dumps(out))                                 # the table is plain JSON


def test_assemble_pools_unequal_runs_by_time_not_by_mean_of_rates():
    runs = [_run("ours", "dummy", 1.0, 10, 1.0, times=[1.0, 1.0]), _run("ours", "dummy", 1.0, 10, 1.0, times=[3.0]),
            _run("peer", "dummy", 1.0, 10, 1.0, times=[2.0])]
    entry = dp.assemble(runs, machine={}, peer_install={}, settings={}, notes=[])["results"]["dummy"]
    assert entry["ours"]["steps_per_s"] == pytest.approx(3 / 5.0)
    assert entry["ratio_ours_over_peer"] == pytest.approx((3 / 5.0) / 0.5)


def test_assemble_keeps_failures_and_leaves_the_ratio_undefined():
    runs = [_run("ours", "cartpole", 0.3, 10, 1.0),
            {"side": "peer", "env": "cartpole", "error": "exit 1", "stderr_tail": "ImportError: dm_control"}]
    entry = dp.assemble(runs, machine={}, peer_install={}, settings={}, notes=[])["results"]["cartpole"]
    assert entry["peer"] is None and entry["ratio_ours_over_peer"] is None
    assert entry["errors"] == [{"side": "peer", "error": "exit 1", "stderr_tail": "ImportError: dm_control"}]


def test_install_commands_put_the_cpu_torch_first_and_keep_it_pinned(tmp_path):
    venv = tmp_path / "peers"
    cmds = dp.install_commands(venv, "/usr/bin/python3", "1.0.52", "4.0.1")
    assert cmds[0] == ["/usr/bin/python3", "-m", "venv", str(venv)]
    py = str(venv / "bin" / "python")
    assert cmds[1] == [py, "-m", "pip", "install", "--quiet", "torch==2.13.0"]
    assert cmds[2][:4] == [py, "-m", "pip", "install"]
    assert "torch==2.13.0" in cmds[2] and "sheeprl==0.8.4" in cmds[2]
    assert "dm_control==1.0.52" in cmds[2] and "mujoco==4.0.1" in cmds[2]
    assert not any(arg == "torch" or arg.startswith("torch>") for cmd in cmds for arg in cmd)
    unpinned = dp.install_commands(venv, "python3", None, None)[2]
    assert "dm_control" in unpinned and not any(a.startswith("mujoco") for a in unpinned)


def test_measure_commands_run_the_peer_by_path_in_its_venv(tmp_path):
    peer = dp.measure_command("peer", "dummy", 5, 20, tmp_path / "v")
    assert peer[0] == str(tmp_path / "v" / "bin" / "python")
    assert Path(peer[1]) == Path(dp.__file__).resolve()
    assert peer[2:] == ["--peer", "dummy", "--warmup", "5", "--timed", "20"]
    ours = dp.measure_command("ours", "cartpole", 1, 2, tmp_path / "v")
    assert ours == [sys.executable, "-m", "otta_lib.bench.dreamer_peers", "--ours", "cartpole", "--warmup", "1",
                    "--timed", "2"]
    with pytest.raises(ValueError):
        dp.measure_command("both", "dummy", 1, 1, tmp_path)


def test_peer_overrides_are_sheeprls_xs_with_vector_keys():
    ov = dp.peer_overrides("dummy", 5, 20)
    for expected in ("exp=dreamer_v3", "algo=dreamer_v3_XS", "env=dummy", "env.id=discrete_dummy",
                     "algo.per_rank_batch_size=16", "algo.per_rank_sequence_length=64", "algo.horizon=15",
                     "fabric.precision=32-true", "algo.mlp_keys.encoder=[state]", "algo.cnn_keys.encoder=[]",
                     "algo.per_rank_pretrain_steps=25", f"algo.learning_starts={dp.FILL_STEPS}"):
        assert expected in ov
    cart = dp.peer_overrides("cartpole", 0, 1)
    assert "env=dmc" in cart and "env.wrapper.task_name=swingup" in cart
    assert "env.wrapper.from_pixels=False" in cart and "env.wrapper.from_vectors=True" in cart
    with pytest.raises(ValueError):
        dp.peer_overrides("walker", 1, 1)
    with pytest.raises(ValueError):
        dp.peer_overrides("dummy", 1, 0)


def test_parse_json_stdout_takes_the_last_json_line():
    assert dp.parse_json_stdout('Seed set to 42\n{"a": 1}\nnoise\n{"b": 2}\n') == {"b": 2}
    with pytest.raises(ValueError):
        dp.parse_json_stdout("no json here\n")


def test_peer_venv_ok_is_none_without_a_venv(tmp_path):
    assert dp.peer_venv_ok(tmp_path / "missing") is None


def test_dummy_env_matches_sheeprls_discrete_dummy_spaces_and_episodes():
    pytest.importorskip("gymnasium")
    env = dp._dummy_env()
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (10,) and env.action_space.n == 2
    assert obs.dtype.name == "float32" and (obs == 0).all()
    ends = [env.step(0)[2] for _ in range(5)]
    assert ends == [False, False, False, False, True]
