# Push-T with a 384-wide one-step student (distill.network), distilled from pusht.yaml's 512-wide teacher and started
# from a 384-wide teacher (dropout 0.1) that `fodmp run` trains on the same data first (distill.init_teacher). The
# data and the 512-wide teacher are pusht.yaml's (same name, same sections), so a run of that recipe is reused.
#   fodmp run recipes/pusht-w384.yaml
# A trade of success for speed, not the default: made from scratch (2026-12-15), 84.0% on the 300 held-out seeds
# against MPD's 89.7% (-5.7 points, p = 0.03; fresh seeds 87.7% against 93.0%, -5.3, p = 0.02), so it misses the
# MPD - 5 goal, while it plans 13.5x faster than MPD warm (0.31 against 4.17 ms, fused, quiet machine), 10.7x with
# the two taking turns, 10.3x in the eval loop. pusht.yaml's 512-wide student is within 5 points of MPD at ~9x.
# (docs/results.md, "A smaller student"; benchmarks/results/narrow-students-recipe.json.)
extends: pusht.yaml
distill:
  run_dir: runs/{name}/student-w384
  network: {kind: mlp, width: 384, depth: 3, dropout: 0.0}
  init_teacher:
    run_dir: runs/{name}/teacher-w384
    dropout: 0.1
