# MetaWorld dial-turn-v3 (medium), 50 expert demonstrations, MPD teacher and FODMP student: docs/recipes.md
extends: base/metaworld.yaml
name: metaworld-dial-turn
env:
  task: dial-turn-v3
distill:
  # The endpoint term with jittered observations (docs/results.md, "Distillation").
  endpoint_weight: 1.0
  endpoint_obs_noise: 0.05
