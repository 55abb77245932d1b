# The Push-T baselines: Diffusion Policy without the MPD teacher's dropout, and its ManiCM-style student: docs/recipes.md
extends: [pusht.yaml, overlays/dp.yaml]
teacher:
  network: {dropout: 0.0}
