# Seconds-long Push-T smoke run for the tests (tiny networks, 4 demonstrations): docs/recipes.md
extends: pusht.yaml
name: pusht-tiny
data:
  episodes: 4
  val_fraction: 0.25
teacher:
  steps: 30
  batch_size: 32
  checkpoint_every: 15
  optim:
    warmup_steps: 5
  network:
    width: 64
    depth: 1
distill:
  endpoint_rollouts: null  # the endpoint term at the demonstrations' states: no rollouts stage in a smoke run
  steps: 30
  network:  # the tiny teacher's shape (pusht.yaml names the full-size one)
    width: 64
    depth: 1
  batch_size: 32
  checkpoint_every: 15
  optim:
    lr: 3.0e-4
    warmup_steps: 5
eval:
  episodes: 2
  max_steps: 60
