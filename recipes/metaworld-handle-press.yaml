# MetaWorld handle-press-v3: 50 scripted-expert demonstrations, ProDMP over the commanded end-effector set-point
# plus gripper (4 DoF), evaluated on 50 held-out episode seeds.
name: metaworld-handle-press
seed: 0
env:
  name: metaworld
  task: handle-press-v3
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
