# A 256-wide one-step student, started from a 256-wide teacher that `fodmp run` trains first: docs/recipes.md
distill:
  run_dir: runs/{name}/student-w256
  network: {kind: mlp, width: 256, depth: 3}
  init_teacher:
    run_dir: runs/{name}/teacher-w256
