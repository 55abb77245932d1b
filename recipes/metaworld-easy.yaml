# The FODMP paper's easy MetaWorld group (reach, push, button-press): one store per task, {task} is the
# task name (e.g. reach-v3). Each task gets its own policy: run directories carry {task} as well.
name: metaworld-easy
seed: 0
env:
  name: metaworld
  suite: easy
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
