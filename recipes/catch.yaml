# Ball catching (MuJoCo): 150 expert demonstrations over the mixed throw levels, MPD and FODMP: docs/recipes.md
name: catch
seed: 0
env:
  name: catch
  difficulty: mixed
  max_episode_steps: 100
decoder:
  name: prodmp
data:
  path: runs/{name}/data.zarr
  episodes: 150
horizon:
  obs: 2
  pred: 16  # 0.32 s of plan at 50 Hz
  act: 4  # replan every 80 ms
eval:
  episodes: 60
teacher:
  steps: 4000
  batch_size: 256
  network: {kind: mlp, width: 512, depth: 3}
  sampler: euler
  sampler_steps: 10
