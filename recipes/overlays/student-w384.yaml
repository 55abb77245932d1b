# A 384-wide one-step student, started from a 384-wide teacher that `fodmp run` trains first: docs/recipes.md
distill:
  run_dir: runs/{name}/student-w384
  network: {kind: mlp, width: 384, depth: 3}
  init_teacher:
    run_dir: runs/{name}/teacher-w384
