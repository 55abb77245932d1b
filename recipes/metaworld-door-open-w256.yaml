# MetaWorld door-open-v3 with a 256-wide one-step student (distill.network), distilled from the recipe's 512-wide
# teacher and started from a 256-wide teacher that `fodmp run` trains on the same data first (distill.init_teacher). The
# data and the 512-wide teacher are metaworld-door-open.yaml's (same name, same sections), so a run of that recipe is
# reused.
# One command:
#   fodmp run recipes/metaworld-door-open-w256.yaml
# Made from scratch by `fodmp run` with these sections (2026-12-15): 100% on the 200 held-out seeds, as the re-
# made MPD (100%), and 16.3x faster per plan than MPD warm (0.33 against 5.39 ms, fused, quiet machine), 14.6x
# with the two taking turns, 12.5x in the eval loop (two evals sharing the machine) (docs/results.md, "A smaller
# student"; benchmarks/results/narrow-students-recipe.json).
extends: metaworld-door-open.yaml
distill:
  run_dir: runs/{name}/student-w256
  # Without the teacher's dropout, as metaworld-door-open.yaml's 512-wide student.
  network: {kind: mlp, width: 256, depth: 3, dropout: 0.0}
  init_teacher:
    run_dir: runs/{name}/teacher-w256
