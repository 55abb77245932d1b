# MetaWorld peg-insert-side-v3 with a 256-wide one-step student (distill.network), distilled from the recipe's
# 512-wide teacher and started from a 256-wide teacher that `fodmp run` trains on the same data first
# (distill.init_teacher). The data and the 512-wide teacher are metaworld-peg-insert-side.yaml's (same name, same
# sections), so a run of that recipe is reused. One command:
#   fodmp run recipes/metaworld-peg-insert-side-w256.yaml
# Made from scratch by `fodmp run` with these sections (2026-12-15): 87.5% on the 200 held-out seeds against the re-
# made MPD's 92.0% (-4.5 points, -9.7 to +0.7, p = 0.14: inside MPD - 5, near its edge), and 18.7x faster per plan
# than MPD warm (0.30 against 5.61 ms, fused, quiet machine), 13.2x with the two taking turns, 11.0x in the eval loop
# (two evals sharing the machine) (docs/results.md, "A smaller student"; benchmarks/results/narrow-students-
# recipe.json).
extends: metaworld-peg-insert-side.yaml
distill:
  run_dir: runs/{name}/student-w256
  network: {kind: mlp, width: 256, depth: 3}
  init_teacher:
    run_dir: runs/{name}/teacher-w256
