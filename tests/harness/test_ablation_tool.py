"""``python -m tools.ablation`` flies a cell end to end: a training flight,
then each test flight paired with its flight without feedforward, records
that survive a rerun, and the table."""
from __future__ import annotations

import json

import pytest

from toolmod import load_tool


@pytest.mark.slow
def test_a_quick_ablation_flies_paired_held_out_flights_and_tables_them(tmp_path, capsys):
    ab = load_tool("ablation")
    out = tmp_path / "abl"
    argv = ["--quick", "--variants", "prc both,oracle,no residual", "--out", str(out)]
    assert ab.main(argv) == 0
    recs = [json.loads(line) for line in (out / "ablation.jsonl").read_text().splitlines()]
    by = {r["variant"]: r for r in recs}
    assert set(by) == {"none", "prc both", "oracle", "no residual"}
    for v in ("prc both", "oracle", "no residual"):
        assert by[v]["rmse_no_ff_m"] == by["none"]["rmse_m"]  # paired with the flight without
        assert by[v]["test_seed"] != by[v]["train_seed"]
    # flowsim's truth fed forward lowers the error: the pipeline acts on the vehicle
    assert by["oracle"]["rmse_m"] < 0.8 * by["none"]["rmse_m"]
    # without the residual the same flight tracks better still: the bound no feedforward passes
    assert by["no residual"]["rmse_m"] < by["oracle"]["rmse_m"]
    md = (out / "ablation.md").read_text()
    assert "| confined | multisine | oracle |" in md and "| confined | multisine | prc both |" in md
    # a rerun flies nothing again: the records are kept, the table the same
    capsys.readouterr()
    assert ab.main(argv) == 0
    assert len((out / "ablation.jsonl").read_text().splitlines()) == len(recs)
    assert (out / "ablation.md").read_text().split("\n", 1)[1] == md.split("\n", 1)[1]
