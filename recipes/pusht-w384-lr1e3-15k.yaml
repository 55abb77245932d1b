# Push-T's 384-wide student (lr 1e-3, 15000 steps), started from a 384-wide teacher: docs/recipes.md
extends: [pusht.yaml, overlays/student-w384.yaml]
distill:
  run_dir: runs/{name}/student-w384-lr1e3-15k
  steps: 15000
  optim: {lr: 1.0e-3}
  init_teacher:
    dropout: 0.1
