# Diffusion Policy baseline on the same Push-T data: chunk decoder, EDM preconditioning; its student is ManiCM-style.
extends: pusht.yaml
decoder:
  name: chunk
teacher:
  run_dir: runs/{name}/dp
distill:
  run_dir: runs/{name}/manicm
