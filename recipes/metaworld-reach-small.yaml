# MetaWorld reach end to end in minutes, the README's main job (50 demonstrations, 256-wide networks): docs/recipes.md
extends: metaworld-reach.yaml
name: metaworld-reach-small
teacher:
  steps: 3000
  network: {kind: mlp, width: 256, depth: 3}
distill:
  steps: 2000
eval:
  episodes: 20
