# What the MetaWorld task recipes share (they add name and env.task): docs/recipes.md
seed: 0
env:
  name: metaworld
  max_episode_steps: 500
decoder:
  name: prodmp
data:
  path: runs/{name}/data.zarr
  episodes: 50
horizon:
  obs: 2
  pred: 16
  act: 8
eval:
  episodes: 50
teacher:
  steps: 4000
  batch_size: 256
  network: {kind: mlp, width: 512, depth: 3}
  sampler: euler
  sampler_steps: 10
distill:
  # the suite's distillation budget, shorter than the default (teacher.steps), at which the default student was
  # measured on the MetaWorld tasks (docs/results.md, "One distillation default")
  steps: 3000
