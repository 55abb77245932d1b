# The B-spline decoder in place of ProDMP, MPD and FODMP beside the ProDMP runs on the same data (--overlay): docs/recipes.md
decoder:
  name: bspline
teacher:
  run_dir: runs/{name}/teacher-bspline
distill:
  run_dir: runs/{name}/student-bspline
