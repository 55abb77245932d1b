# MetaWorld dial-turn-v3: 50 scripted-expert demonstrations, ProDMP over the commanded end-effector set-point
# plus gripper (4 DoF), evaluated on 50 held-out episode seeds.
name: metaworld-dial-turn
seed: 0
env:
  name: metaworld
  task: dial-turn-v3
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
# Sized for a 2-core CPU: ~13 optimizer steps/s on one thread, so ~5 minutes of teacher training.
teacher:
  steps: 4000
  batch_size: 256
  network: {kind: mlp, width: 512, depth: 3}
  sampler: euler
  sampler_steps: 10
distill:
  steps: 3000
  # The endpoint term (README, Distillation): 100% on 200 held-out seeds against 93% without it (MPD: 100%).
  endpoint_weight: 1.0
  endpoint_obs_noise: 0.05
