# Seconds-long Push-T smoke run for tests: 4 expert episodes (collect counts successes, and the expert
# needs ~100 of its 300 steps, so episodes keep the full cap and end at success: ~0.5-1 s each), tiny
# networks and step counts, and 2 eval episodes cut to 60 steps (an untrained policy would use all 300).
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
