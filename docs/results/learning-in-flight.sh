#!/bin/bash
# Learning in flight, held out: cold starts and scene changes, seeds 0-2, 60 s
# flights (a few minutes on 2 cores). Run it in an empty directory; each demo
# writes its flights under ./NAME and its JSON to NAME.json, and the runs are
# joined into ./learning-in-flight.json (what docs/results/ holds, with the
# commit of the checkout that flew them).
set -u
for s in 0 1 2; do
  for to in confined duct; do
    prc-sitl demo --scene ground --scene-change 40:$to --no-offset-tracker --duration 60 --seed $s \
      --out g2$to-$s --json > g2$to-$s.json 2> g2$to-$s.err
  done
  prc-sitl demo --cold-start --duration 60 --seed $s --out cold-$s --json > cold-$s.json 2> cold-$s.err
done
commit=$(git -C "$(dirname "$0")" rev-parse --short HEAD)
python3 - "$commit" <<'PY'
import json, sys
KEYS = ("scene", "test_seed", "train_seed", "rmse_no_ff_m", "rmse_ff_m", "rmse_reduction", "cold_start",
        "first_accepted_refit_after_tracking_s", "first_feedforward_after_tracking_s", "feedforward_on_fraction",
        "offset_tracker")
runs = {}
for name in [f"{k}-{s}" for s in range(3) for k in ("g2confined", "g2duct", "cold")]:
    d = json.load(open(f"{name}.json"))
    r = {k: d.get(k) for k in KEYS}
    if "scene_change" in d:
        sc = {k: v for k, v in d["scene_change"].items() if k != "no_ff"}
        sc["no_ff_rmse_after_change_m"] = d["scene_change"]["no_ff"]["rmse_after_change_m"]
        sc["no_ff_recovery_s"] = d["scene_change"]["no_ff"]["recovery_s"]
        r["scene_change"] = sc
    r["refits"] = [[round(e["t_s"], 2), e["outcome"], e["trigger"]] for e in d["refits"]]
    runs[name] = r
json.dump({"commit": sys.argv[1], "command": "docs/results/learning-in-flight.sh", "runs": runs},
          open("learning-in-flight.json", "w"), indent=1)
print("learning-in-flight.json:", ", ".join(runs))
PY
