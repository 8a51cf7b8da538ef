"""The committed results: the ablation table is what its records say, and
the README quotes that table. Regenerate both with
``python tools/ablation.py --out runs/ablation`` (see docs/results/README.md)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from toolmod import load_tool

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "docs" / "results"


RUNS = [RESULTS, RESULTS / "head"]


def _records(where=RESULTS):
    return [json.loads(line) for line in (where / "ablation.jsonl").read_text().splitlines() if line.strip()]


@pytest.mark.parametrize("where", RUNS, ids=lambda p: p.name)
def test_the_committed_ablation_table_is_what_its_records_say(where):
    ab = load_tool("ablation")
    committed = json.loads((where / "ablation.json").read_text())

    class Args:  # the run's own settings, as the committed summary names them
        duration = committed["duration_s"]
        seeds = committed["test_seeds"]
        train_seeds = committed["train_seeds"]
        epochs = committed["epochs"]

    again = ab.summarise(_records(where), Args)
    assert again["rows"] == committed["rows"]
    md = (where / "ablation.md").read_text()
    # the table below its header line is the summary's, row for row
    assert md.split("\n", 1)[1] == ab.to_markdown({**again, "commit": committed["commit"],
                                                  "date": committed["date"]}).split("\n", 1)[1]


@pytest.mark.parametrize("where", RUNS, ids=lambda p: p.name)
def test_each_ablation_flight_was_held_out_and_paired(where):
    recs = _records(where)
    assert recs
    base = {(r["scene"], r["trajectory"], r["test_seed"]): r for r in recs if r["variant"] == "none"}
    for r in recs:
        assert r["test_seed"] != r["train_seed"]  # never the training flight's seed
        if r["variant"] != "none":  # every feedforward flight has its paired flight without
            assert r["rmse_no_ff_m"] == base[(r["scene"], r["trajectory"], r["test_seed"])]["rmse_m"]


@pytest.mark.parametrize("where", RUNS, ids=lambda p: p.name)
def test_the_readme_quotes_the_committed_tables(where):
    committed = json.loads((where / "ablation.json").read_text())
    readme = (REPO / "README.md").read_text()
    for r in committed["rows"]:
        if r["scene"] == "confined" and r["variant"] in ("prc both", "prc frozen"):
            st = r["rmse_reduction"]
            assert f"{100 * st['median']:.1f} [{100 * st['min']:.1f}, {100 * st['max']:.1f}]" in readme, r


def test_the_readme_quotes_the_learning_in_flight_record():
    rec = json.loads((RESULTS / "learning-in-flight.json").read_text())["runs"]
    readme = " ".join((REPO / "README.md").read_text().split())
    cold = " / ".join(f"{100 * rec[f'cold-{s}']['rmse_reduction']:.1f}" for s in range(3))
    assert f"{cold} % lower altitude RMSE" in readme, cold
    for to in ("confined", "duct"):
        rec_s = " / ".join(f"{rec[f'g2{to}-{s}']['scene_change']['recovery_s']:.1f}" for s in range(3))
        assert f"{rec_s} s ({to})" in readme, rec_s
    firsts = [rec[f"g2{to}-{s}"]["scene_change"]["first_accepted_refit_after_change_s"]
              for to in ("confined", "duct") for s in range(3)]
    assert f"{min(firsts):.1f}-{max(firsts):.1f} s after the change" in readme, firsts
