# MetaWorld push with a 256-wide one-step student (distill.network), distilled from the recipe's 512-wide teacher
# and started from a 256-wide teacher trained on the same data (distill.init_from). 100% on 50 held-out seeds, as the
# 512-wide student, and about 14x faster per plan than MPD instead of 8x (README, Latency). The data and the
# 512-wide teacher are metaworld-push.yaml's (same name, same sections); the starting point needs the data first:
#   fodmp collect recipes/metaworld-push.yaml
#   fodmp train-teacher recipes/metaworld-push.yaml --set teacher.network.width=256 --out runs/metaworld-push/teacher-w256
#   fodmp run recipes/metaworld-push-w256.yaml
extends: metaworld-push.yaml
distill:
  run_dir: runs/{name}/student-w256
  network: {kind: mlp, width: 256, depth: 3}
  init_from: runs/{name}/teacher-w256
