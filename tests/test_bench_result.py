"""``otta_lib.bench.write_result``: every benchmark's JSON lands whole or not at all."""

import json

import pytest

from otta_lib.bench import write_result


def test_a_result_is_written_as_json_into_a_new_folder(tmp_path):
    out = tmp_path / "bench" / "x.json"
    assert write_result(out, {"ratio": 1.5, "rows": [1, 2]}) == out
    assert json.loads(out.read_text()) == {"ratio": 1.5, "rows": [1, 2]}


def test_a_result_that_cannot_be_written_leaves_the_last_good_one_and_no_temporary(tmp_path):
    out = tmp_path / "x.json"
    write_result(out, {"ratio": 1.0})
    with pytest.raises(TypeError, match="not JSON serializable"):
        write_result(out, {"ratio": object()})
    assert json.loads(out.read_text()) == {"ratio": 1.0}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]
