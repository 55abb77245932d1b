# MetaWorld reach-v3 (easy), 50 expert demonstrations, MPD teacher and FODMP student: docs/recipes.md
extends: base/metaworld.yaml
name: metaworld-reach
env:
  task: reach-v3
