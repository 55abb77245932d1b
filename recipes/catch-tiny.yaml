# Seconds-long catch smoke run for the tests (tiny networks, 4 demonstrations): docs/recipes.md
extends: catch.yaml
name: catch-tiny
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
  endpoint_weight: 0.0  # Algorithm 1's loss alone: no rollouts stage in a seconds-long smoke run
  steps: 30
  batch_size: 32
  checkpoint_every: 15
  optim:
    warmup_steps: 5
eval:
  episodes: 2
  max_steps: 100
