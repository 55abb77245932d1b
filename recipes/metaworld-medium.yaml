# The FODMP paper's medium MetaWorld group (dial-turn, door-open, handle-press): one store per task, {task} is the
# task name (e.g. dial-turn-v3). Each task gets its own policy: run directories carry {task} as well.
name: metaworld-medium
seed: 0
env:
  name: metaworld
  suite: medium
  max_episode_steps: 500
decoder:
  name: prodmp
data:
  path: runs/{name}/{task}.zarr
  episodes: 50
horizon:
  obs: 2
  pred: 16
  act: 8
teacher:
  run_dir: runs/{name}/{task}/teacher
distill:
  run_dir: runs/{name}/{task}/student
eval:
  episodes: 50
