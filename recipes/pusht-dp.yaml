# Diffusion Policy baseline on the same Push-T data: chunk decoder, EDM preconditioning; its student is ManiCM-style.
extends: pusht.yaml
decoder:
  name: chunk
teacher:
  run_dir: runs/{name}/dp
  # Without pusht.yaml's dropout, which costs DP 1-2 points (89% against 90% at act 4; pusht.yaml's comments).
  network: {dropout: 0.0}
distill:
  run_dir: runs/{name}/manicm
  # The ManiCM-style rows were measured without the endpoint term the ProDMP recipe sets.
  endpoint_weight: 0.0
  endpoint_obs_noise: 0.0
