"""The LBM studies' records are written whole or not at all."""
import json

import pytest

from flowsim.lbm.records import write_record


def test_a_record_is_written_whole_and_returned_as_text(tmp_path):
    out = tmp_path / "study.json"
    text = write_record({"rows": [1.0, 2.0]}, out)
    assert json.loads(out.read_text()) == json.loads(text) == {"rows": [1.0, 2.0]}
    assert out.read_text() == text + "\n"
    assert [p.name for p in tmp_path.iterdir()] == ["study.json"]  # no temporary file left
    assert write_record({"a": 1}, None) == json.dumps({"a": 1}, indent=1)  # without --out: the text only


def test_a_record_that_cannot_be_written_leaves_the_one_before(tmp_path):
    out = tmp_path / "study.json"
    write_record({"rows": [1.0]}, out)
    with pytest.raises(TypeError):
        write_record({"rows": [object()]}, out)  # not JSON
    with pytest.raises(FileNotFoundError):
        write_record({"rows": [2.0]}, tmp_path / "no-such-folder" / "study.json")
    assert json.loads(out.read_text()) == {"rows": [1.0]}
    assert [p.name for p in tmp_path.iterdir()] == ["study.json"]
