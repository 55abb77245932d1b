# MetaWorld dial-turn-v3 (medium), 50 expert demonstrations, MPD teacher and FODMP student: docs/recipes.md
extends: base/metaworld.yaml
name: metaworld-dial-turn
env:
  task: dial-turn-v3
