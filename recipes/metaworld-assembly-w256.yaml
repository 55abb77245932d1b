# MetaWorld assembly-v3 with a 256-wide one-step student (distill.network), distilled from the recipe's 512-wide teacher
# and started from a 256-wide teacher that `fodmp run` trains on the same data first (distill.init_teacher). The data
# and the 512-wide teacher are metaworld-assembly.yaml's (same name, same sections), so a run of that recipe is reused.
# One command:
#   fodmp run recipes/metaworld-assembly-w256.yaml
# Made from scratch by `fodmp run` with these sections (2026-12-15): 100% on the 200 held-out seeds, as the re-
# made MPD (100%), and 21.8x faster per plan than MPD warm (0.25 against 5.42 ms, fused, quiet machine), 15.0x
# with the two taking turns, 12.9x in the eval loop (two evals sharing the machine) (docs/results.md, "A smaller
# student"; benchmarks/results/narrow-students-recipe.json).
extends: metaworld-assembly.yaml
distill:
  run_dir: runs/{name}/student-w256
  network: {kind: mlp, width: 256, depth: 3}
  init_teacher:
    run_dir: runs/{name}/teacher-w256
