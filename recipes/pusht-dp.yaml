# Diffusion Policy baseline on the same Push-T data: chunk decoder, EDM preconditioning; its student is ManiCM-style.
extends: pusht.yaml
decoder:
  name: chunk
teacher:
  run_dir: runs/{name}/dp
  # Without pusht.yaml's dropout: with it DP read 1.7 and 2.0 points lower at act 4 (not significant; pusht.yaml).
  network: {dropout: 0.0}
distill:
  run_dir: runs/{name}/manicm
  # The ManiCM-style rows were measured without the endpoint term the ProDMP recipe sets.
  endpoint_weight: 0.0
  endpoint_obs_noise: 0.0
