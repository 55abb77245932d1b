# MetaWorld peg-insert-side-v3 with a 384-wide one-step student (distill.network), distilled from the recipe's
# 512-wide teacher and started from a 384-wide teacher that `fodmp run` trains on the same data first
# (distill.init_teacher). The data and the 512-wide teacher are metaworld-peg-insert-side.yaml's (same name, same
# sections), so a run of that recipe is reused.
#   fodmp run recipes/metaworld-peg-insert-side-w384.yaml
# Made by that command (2026-12-15): 95.5% on the 200 held-out seeds against the MPD's 92.0% (+3.5 points, p = 0.21)
# and the 256-wide student's 87.5%; 97.0% on seeds 1100000-1100199 against 95.5% (DP: 98.0% on both). It plans
# 10.3-10.8x faster than MPD warm on a slow machine, its plan as quick as metaworld-reach-w384.yaml's timed beside it;
# in the eval loop 11.6x with the numpy planner (0.32-0.34 against 3.75 ms; 7.9-9.8x with the torch one)
# (docs/results.md, "Narrow students on every task"; benchmarks/results/paired-peg-w384-{200,val200}.json).
extends: metaworld-peg-insert-side.yaml
distill:
  run_dir: runs/{name}/student-w384
  network: {kind: mlp, width: 384, depth: 3}
  init_teacher:
    run_dir: runs/{name}/teacher-w384
