# MetaWorld peg-insert-side-v3 (hard), 50 expert demonstrations, MPD teacher and FODMP student: docs/recipes.md
extends: base/metaworld.yaml
name: metaworld-peg-insert-side
env:
  task: peg-insert-side-v3
