# Push-T with a 448-wide one-step student (distill.network), distilled from pusht.yaml's 512-wide teacher and started
# from a 448-wide teacher (dropout 0.1) that `fodmp run` trains on the same data first (distill.init_teacher). The
# data and the 512-wide teacher are pusht.yaml's (same name, same sections), so a run of that recipe is reused.
#   fodmp run recipes/pusht-w448.yaml
# The narrow Push-T student that is within 5 points of MPD: made from scratch (2026-12-15), 86.0% on the 300 held-out
# seeds against MPD's 89.7% (-3.7 points, p = 0.17; fresh seeds 88.7% against 93.0%, -4.3, p = 0.07). It plans 10.7x
# faster than MPD warm (0.53 against 5.64 ms, fused, quiet machine), but only 8.0-8.6x with the two taking turns and
# 9.9x in the eval loop. pusht-w384.yaml is faster (13.8x warm) and 2 points lower (84.0%, not a significant gap).
# (docs/results.md, "Narrow students on every task"; benchmarks/results/pusht-narrow-students.json.)
extends: pusht.yaml
distill:
  run_dir: runs/{name}/student-w448
  network: {kind: mlp, width: 448, depth: 3, dropout: 0.0}
  init_teacher:
    run_dir: runs/{name}/teacher-w448
    dropout: 0.1
