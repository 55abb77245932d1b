# Issue 32's first candidate distill default (D1), for benchmarks/distill_default.py --candidate: a 384x3 student
# from a 384-wide teacher of the recipe's training (distill.init_teacher), the endpoint term at 60 of the MPD
# teacher's own closed-loop episodes (distill.endpoint_rollouts), no observation jitter, the recipe's distillation
# steps and learning rate. docs/results.md, "One distillation default". D1-D3 were measured at the recipes' steps
# before the default student's (Push-T 9000, catch 3000); since then a Push-T recipe distils the teacher's 15000:
# `--set distill.steps=9000` reproduces them.
distill:
  network: {kind: mlp, width: 384, depth: 3, dropout: 0.0}
  init_teacher:
    run_dir: runs/{name}/teacher-w384
  endpoint_weight: 1.0
  endpoint_obs_noise: 0.0
  endpoint_rollouts: {episodes: 60}
