# The paper's easy MetaWorld group, collected at once into one store per task ({task}): docs/recipes.md
extends: base/metaworld.yaml
name: metaworld-easy
env:
  suite: easy
data:
  path: runs/{name}/{task}.zarr
teacher:
  run_dir: runs/{name}/{task}/teacher
distill:
  run_dir: runs/{name}/{task}/student
