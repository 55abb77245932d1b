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
  # Steps of each plan executed before replanning; an execution setting (training never reads it, so changing it
  # re-runs only `fodmp run`'s evals). 4, not Diffusion Policy's 8: chosen on the docs/results.md table's 300 held-out seeds
  # (DP 90% against 83%, FODMP 80% against 72%, MPD 83% against 77%), and it held on 300 fresh ones (1100000-: DP
  # 93% against 79%, FODMP 79% against 72%, MPD 83% against 82%) (docs/results.md, "Push-T: how many steps of each plan to
  # execute").
  act: 4
eval:
  episodes: 100
# Sized for a 2-core CPU: ~13 optimizer steps/s on one thread, so ~20 minutes of teacher training and about an
# hour of distillation. Figures below: act 4, 300 held-out seeds (1000000-), then 300 fresh ones (1100000-).
teacher:
  steps: 15000
  batch_size: 256
  checkpoint_every: 1000
  # Dropout 0.05 makes the better MPD, 90% against 83% without it (fresh: 93% against 83%), and the better one-call
  # student, 87% against 80% (91% against 79%). DP reads a little lower with it (89% against 90%; 91% against
  # 93%; not significant), so pusht-dp.yaml trains DP without it.
  network: {kind: mlp, width: 512, depth: 3, dropout: 0.05}
  sampler: euler
  sampler_steps: 10
distill:
  # 87% after 9000 steps against 85% after 3000 (fresh: 91% against 89%; neither gap significant).
  steps: 9000
  # The teacher's shape, initialised from its weights, without its dropout (the student measured above).
  network: {kind: mlp, width: 512, depth: 3, dropout: 0.0}
  # The endpoint term (README, Distillation): 72% on 300 held-out seeds in one call, against 61% without it
  # (MPD: 77%; the recipe's settings before dropout and act 4); jitter 0.2 read the same 72%, 0.05 70%, none 64%.
  endpoint_weight: 1.0
  endpoint_obs_noise: 0.1
