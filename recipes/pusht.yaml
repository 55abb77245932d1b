# Push-T (Diffusion Policy's task, pymunk 7), 200 expert demonstrations, MPD teacher and FODMP student: docs/recipes.md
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
  act: 4
eval:
  episodes: 100
teacher:
  steps: 15000
  batch_size: 256
  checkpoint_every: 1000
  network: {kind: mlp, width: 512, depth: 3, dropout: 0.05}
  sampler: euler
  sampler_steps: 10
