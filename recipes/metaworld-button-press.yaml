# MetaWorld button-press-v3 (easy), 50 expert demonstrations, MPD teacher and FODMP student: docs/recipes.md
extends: base/metaworld.yaml
name: metaworld-button-press
env:
  task: button-press-v3
