# Push-T with a 384-wide one-step student (distill.network), distilled from pusht.yaml's 512-wide teacher and started
# from a 384-wide teacher (dropout 0.1) that `fodmp run` trains on the same data first (distill.init_teacher). The
# data and the 512-wide teacher are pusht.yaml's (same name, same sections), so a run of that recipe is reused.
#   fodmp run recipes/pusht-w384.yaml
extends: pusht.yaml
distill:
  run_dir: runs/{name}/student-w384
  network: {kind: mlp, width: 384, depth: 3, dropout: 0.0}
  init_teacher:
    run_dir: runs/{name}/teacher-w384
    dropout: 0.1
