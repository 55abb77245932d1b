# MetaWorld hammer-v3 (hard), 50 expert demonstrations, MPD teacher and FODMP student: docs/recipes.md
extends: base/metaworld.yaml
name: metaworld-hammer
env:
  task: hammer-v3
