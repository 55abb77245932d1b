# MetaWorld push with a 256-wide one-step student (distill.network), distilled from the recipe's 512-wide teacher
# and started from a 256-wide teacher that `fodmp run` trains on the same data first (distill.init_teacher: the
# recipe's teacher section with the student's network). The data and the 512-wide teacher are metaworld-push.yaml's
# (same name, same sections), so a run of that recipe is reused. One command:
#   fodmp run recipes/metaworld-push-w256.yaml
# Made from scratch by that command (2026-12-15): 100% on the 200 held-out seeds, as MPD, and 18.8x faster per plan
# than MPD warm (0.26 against 4.85 ms, fused, quiet machine), 14.0x with the two taking turns, 11.5x in the eval loop
# (docs/results.md, "A smaller student"; benchmarks/results/narrow-students-recipe.json).
extends: metaworld-push.yaml
distill:
  run_dir: runs/{name}/student-w256
  network: {kind: mlp, width: 256, depth: 3}
  init_teacher:
    run_dir: runs/{name}/teacher-w256
