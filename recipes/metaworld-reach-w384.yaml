# MetaWorld reach-v3 with a 384-wide one-step student (distill.network), distilled from the recipe's 512-wide teacher
# and started from a 384-wide teacher that `fodmp run` trains on the same data first (distill.init_teacher). The data
# and the 512-wide teacher are metaworld-reach.yaml's (same name, same sections), so a run of that recipe is reused.
# One command:
#   fodmp run recipes/metaworld-reach-w384.yaml
# Made from scratch by `fodmp run` (2026-12-15): 96.0% on the 200 held-out seeds against the re-made MPD's 98.5%
# (-2.5 points, p = 0.23), 93.0% against 96.0% on seeds 1100000-1100199 (-3.0), and 15.4x faster per plan than MPD
# warm (0.38 against 5.76 ms, fused, quiet machine), 10.6x with the two taking turns, 11.5x in the eval loop (9.6x on
# another day; 11.6x with the numpy planner, 0.32-0.35 against 3.73-3.85 ms). Re-evaluated with the numpy planner:
# 95.5% against 98.0% held out, 91.5% against 97.0% fresh (-5.5; float32 rounding moved 9 of the 200 fresh seeds).
# A second distill under seed 1 (same starting point): 95.0% held out (-3.0), 92.5% fresh (-4.5)
# (benchmarks/results/paired-reach-w384-seed1-numpy-{200,val200}.json).
# With the endpoint term at the MPD teacher's own closed-loop states instead of the demonstrations'
# (metaworld-reach-w384-eo.yaml): 99.5%/98.0% held out and 99.0%/99.0% fresh over two runs; that recipe is the narrow
# set's reach student now.
# At 256 wide reach's student reads 66.5%: distillation damages its starting point there (docs/results.md, "Narrow students
# on every task"; benchmarks/results/narrow-students-recipe.json, reach-narrow-students.json).
extends: metaworld-reach.yaml
distill:
  run_dir: runs/{name}/student-w384
  network: {kind: mlp, width: 384, depth: 3}
  # The endpoint term on the demonstrations' states (no jitter: reach reads its goal from the observation):
  # 96.0% on the held-out seeds against 92.5% without it, 93.0% against 93.5% on seeds 1100000-1100199.
  endpoint_weight: 1.0
  init_teacher:
    run_dir: runs/{name}/teacher-w384
