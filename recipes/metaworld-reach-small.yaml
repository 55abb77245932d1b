# MetaWorld reach end to end in minutes, the README's main job (50 demonstrations, 256-wide networks): docs/recipes.md
extends: metaworld-reach.yaml
name: metaworld-reach-small
teacher:
  steps: 3000
  network: {kind: mlp, width: 256, depth: 3}
distill:
  steps: 2000
  # Algorithm 1's loss alone, as measured for the main job: the default's endpoint term and its rollouts stage
  # would take it past 10 minutes on two cores (docs/recipes.md)
  endpoint_weight: 0.0
eval:
  episodes: 20
