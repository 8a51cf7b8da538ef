#!/bin/bash
# Learning in flight, held out: cold starts and scene changes, seeds 0-2, 60 s
# flights (about 15 minutes on 2 cores). Run it in an empty directory; each
# demo writes its flights under ./NAME and its JSON to NAME.json.
# docs/results/learning-in-flight.json holds what it gave at 774f269.
set -u
for s in 0 1 2; do
  for to in confined duct; do
    prc-sitl demo --scene ground --scene-change 40:$to --no-offset-tracker --duration 60 --seed $s \
      --out g2$to-$s --json > g2$to-$s.json 2> g2$to-$s.err
  done
  prc-sitl demo --cold-start --duration 60 --seed $s --out cold-$s --json > cold-$s.json 2> cold-$s.err
done
