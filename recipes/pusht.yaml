# Push-T (Diffusion Policy's task, pymunk 7): 200 demonstrations from the planning expert, low-dim
# keypoint observations (9 block keypoints + agent = 20-D), ProDMP over the 2-D absolute target positions.
# Success: coverage > 0.95 at any step of a 300-step episode; score: mean over episodes of the max
# normalized coverage (Diffusion Policy's). Evaluated on 100 seeds disjoint from the collection seeds.
name: pusht
seed: 0
env:
  name: pusht
  obs_mode: keypoints
  max_episode_steps: 300
decoder:
  name: prodmp
data:
  path: runs/{name}/data.zarr
  episodes: 200
horizon:
  obs: 2
  pred: 16
  # Diffusion Policy's setting, kept so the README's Push-T table describes this recipe. Every policy measured reads
  # higher executing 4 steps, DP 90% and FODMP 80% against 83% and 72%: `fodmp eval RUN --act-steps 4` (README,
  # "Push-T: how many steps of each plan to execute").
  act: 8
eval:
  episodes: 100
# Sized for a 2-core CPU: ~13 optimizer steps/s on one thread, so ~20 minutes of teacher training.
# No regularisation on purpose: `--set teacher.network.dropout=0.05` makes a better MPD (86% against 77%, 300 seeds)
# and, evaluated with --act-steps 4, a better one-call student (87% after 9000 distillation steps, 85% after 3000,
# against 80%), but a worse DP (72% against 83%, act 8), and benchmarks/methods.py trains DP from this section.
teacher:
  steps: 15000
  batch_size: 256
  checkpoint_every: 1000
  network: {kind: mlp, width: 512, depth: 3}
  sampler: euler
  sampler_steps: 10
distill:
  steps: 3000
  # The endpoint term (README, Distillation): 72% on 300 held-out seeds in one call, against 61% without it
  # (MPD: 77%); jitter 0.2 read the same 72%, 0.05 70%, none 64%.
  endpoint_weight: 1.0
  endpoint_obs_noise: 0.1
