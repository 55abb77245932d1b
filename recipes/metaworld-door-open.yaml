# MetaWorld door-open-v3 (medium), 50 expert demonstrations, MPD teacher and FODMP student: docs/recipes.md
extends: base/metaworld.yaml
name: metaworld-door-open
env:
  task: door-open-v3
teacher:
  # Dropout 0.05: MPD 99.5% against 93.5% without it on 200 choosing seeds (docs/results.md).
  network: {kind: mlp, width: 512, depth: 3, dropout: 0.05}
