# Diffusion Policy baseline on the same data: the chunk decoder (raw 4-D targets), EDM preconditioning.
# Its distilled student is the ManiCM-style baseline.
extends: metaworld-dial-turn.yaml
decoder:
  name: chunk
teacher:
  run_dir: runs/{name}/dp
distill:
  run_dir: runs/{name}/manicm
  # The ManiCM-style rows were measured without the endpoint term the ProDMP recipe sets.
  endpoint_weight: 0.0
  endpoint_obs_noise: 0.0
