"""The committed results: the ablation table is what its records say, and
the README's results table and the figures it quotes are the records'
(a table joined from runs at several commits says which cells each flew).
Regenerate the records with ``python -m tools.ablation --out runs/ablation``
(see docs/results/README.md)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from toolmod import load_tool

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "docs" / "results"


RUNS = [RESULTS]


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


def _fmt(st, scale=100.0, digits=1):
    f = f"{{:.{digits}f}}"
    return f"{f.format(st['median'] * scale)} [{f.format(st['min'] * scale)}, {f.format(st['max'] * scale)}]"


def _readme_results_table():
    """The README's one results table: {row label: [cell, ...]}, and its column heads."""
    section = (REPO / "README.md").read_text().split("\n## Results\n", 1)[1].split("\n## ", 1)[0]
    lines = [ln for ln in section.splitlines() if ln.startswith("|")]
    split = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines]
    head, body = split[0], split[2:]
    return section, head, {r[0]: r[1:] for r in body}


README_ROWS = {  # the README's row labels: the ablation's variants
    "PRC, default (refit, per-tick tracker, offset tracker)": "prc both",
    "PRC, refit and per-tick tracker": "prc refit",
    "PRC, offset tracker only": "prc offset",
    "PRC, frozen after training": "prc frozen",
    "MLP": "mlp",
    "TCN": "tcn",
    "ground effect (Sanchez-Cuevas)": "ground-effect",
    "oracle: flowsim's true residual, one tick old (evaluation only)": "oracle",
    "reference: the same flight with no residual in flowsim": "no residual",
}
BASELINES = ("mlp", "tcn", "ground-effect")
GOALS = {"prc both": 0.75, "prc refit": 0.75, "prc frozen": 0.50}  # issue 28, confined cells (median)


def test_the_readme_results_table_is_the_committed_table():
    committed = json.loads((RESULTS / "ablation.json").read_text())
    rows = {(r["scene"], r["trajectory"], r["variant"]): r for r in committed["rows"]}
    section, head, table = _readme_results_table()
    # it says when and at which commit the flights were flown
    assert f"`{committed['commit']}`" in section and committed["date"] in section
    cells = [tuple(h.split(" ")) for h in head[1:-1]]  # "ground multisine" -> (scene, trajectory)
    assert head[-1] == "goal (confined)" and sorted(cells) == sorted(tuple(c.split(":")) for c in committed["cells"])
    assert set(table) == set(README_ROWS) | {"none: altitude RMSE (cm)", "best baseline's NRMSE",
                                             "PRC default: prediction NRMSE (true residual)"}
    for label, variant in README_ROWS.items():
        assert table[label][:-1] == [_fmt(rows[c + (variant,)]["rmse_reduction"]) for c in cells], label
    assert table["none: altitude RMSE (cm)"][:-1] == [
        f"{rows[c + ('prc both',)]['rmse_no_ff_cm']['median']:.2f}" for c in cells]
    assert table["PRC default: prediction NRMSE (true residual)"][:-1] == [
        f"{rows[c + ('prc both',)]['prediction_nrmse_true']['median']:.3f}" for c in cells]
    best = []
    for c in cells:
        b = min(BASELINES, key=lambda v: rows[c + (v,)]["prediction_nrmse_true"]["median"])
        best.append(f"{rows[c + (b,)]['prediction_nrmse_true']['median']:.3f} ({b})")
    assert table["best baseline's NRMSE"][:-1] == best
    # where a confined cell falls short of its goal, the goal column says so
    for label, variant in README_ROWS.items():
        goal = table[label][-1]
        if variant not in GOALS:
            assert goal == "", label
            continue
        met = {c[1]: rows[c + (variant,)]["rmse_reduction"]["median"] >= GOALS[variant]
               for c in cells if c[0] == "confined"}
        assert goal.startswith(f"{100 * GOALS[variant]:.0f} %:"), label
        if not any(met.values()):
            assert goal.endswith("**not met**"), label
        else:
            for trajectory, ok in met.items():
                assert (f"met on {trajectory}" if ok else f"**not met** on {trajectory}") in goal, label


def test_the_readme_quotes_the_learning_in_flight_record():
    rec = json.loads((RESULTS / "learning-in-flight.json").read_text())["runs"]
    readme = " ".join((REPO / "README.md").read_text().split())
    cold = " / ".join(f"{100 * rec[f'cold-{s}']['rmse_reduction']:.1f}" for s in range(3))
    assert f"{cold} % lower altitude RMSE" in readme, cold
    for key, words in (("first_accepted_refit_after_tracking_s", "accepts its first readout"),
                       ("first_feedforward_after_tracking_s", "feeds it forward from")):
        quoted = " / ".join(f"{rec[f'cold-{s}'][key]:.1f}" for s in range(3))
        assert f"{words} {quoted} s" in readme, quoted
    for to in ("confined", "duct"):
        rec_s = " / ".join(f"{rec[f'g2{to}-{s}']['scene_change']['recovery_s']:.1f}" for s in range(3))
        assert f"{rec_s} s ({to}" in readme, rec_s
    no_ff = " / ".join(f"{rec[f'g2confined-{s}']['scene_change']['no_ff_recovery_s']:.1f}" for s in range(3))
    assert f"without feedforward {no_ff} s" in readme, no_ff
    firsts = [rec[f"g2{to}-{s}"]["scene_change"]["first_accepted_refit_after_change_s"]
              for to in ("confined", "duct") for s in range(3)]
    assert f"{min(firsts):.1f}-{max(firsts):.1f} s after the change" in readme, firsts
