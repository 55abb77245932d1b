# MetaWorld door-open-v3: 50 scripted-expert demonstrations, ProDMP over the commanded end-effector set-point
# plus gripper (4 DoF), evaluated on 50 held-out episode seeds.
name: metaworld-door-open
seed: 0
env:
  name: metaworld
  task: door-open-v3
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
