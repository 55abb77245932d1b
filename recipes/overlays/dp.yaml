# The baselines on a task's data, Diffusion Policy and its ManiCM-style student (--overlay): docs/recipes.md
decoder:
  name: chunk
teacher:
  run_dir: runs/{name}/dp
distill:
  run_dir: runs/{name}/manicm
  network: null  # ManiCM distils into the teacher's own network and weights
  endpoint_weight: 0.0
  endpoint_obs_noise: 0.0
  endpoint_rollouts: null
