# Reach's 384-wide student with the endpoint term at 200 of MPD's own closed-loop episodes: docs/recipes.md
extends: [metaworld-reach.yaml, overlays/student-w384.yaml]
distill:
  run_dir: runs/{name}/student-w384-eo
  endpoint_weight: 1.0
  endpoint_rollouts: {episodes: 200, seed: 1200000}
