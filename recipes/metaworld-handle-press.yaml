# MetaWorld handle-press-v3 (medium), 50 expert demonstrations, MPD teacher and FODMP student: docs/recipes.md
extends: base/metaworld.yaml
name: metaworld-handle-press
env:
  task: handle-press-v3
