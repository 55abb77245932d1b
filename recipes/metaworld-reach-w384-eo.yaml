# MetaWorld reach-v3's 384-wide student (metaworld-reach-w384.yaml) with the endpoint term drawn at the MPD teacher's
# own closed-loop states instead of the demonstrations' (as metaworld-door-open.yaml does): `fodmp run` first records
# 200 of the teacher's episodes (seeds 1200000-1200199, apart from every eval's; ~1300 plans, ~5 minutes) as a stage
# before distill. The data, the 512-wide teacher and the 384-wide starting point are metaworld-reach-w384.yaml's.
#   fodmp run recipes/metaworld-reach-w384-eo.yaml
# Made (2026-12-16) as two runs of this distill stage, seeds 0 and 1, from the same starting point (`fodmp distill
# recipes/metaworld-reach-w384.yaml --set seed=S --set distill.init_teacher=null --set
# distill.init_from=runs/metaworld-reach/teacher-w384 --set distill.endpoint_observations=ROLLOUTS --out ...`, the
# rollouts recorded by `fodmp eval runs/metaworld-reach/teacher --episodes 200 --seed 1200000 --record-inputs
# ROLLOUTS`), evaluated with the numpy planner on the 200 held-out and 200 fresh seeds: 99.5% and 99.0% for seed 0,
# 98.0% and 99.0% for seed 1, against MPD's 98.0% and 97.0% and the demonstrations-state recipe's two runs' 95.25%
# and 92.0% (+3.5 held out, +7.0 fresh, averaged over the two runs each). The same network, so the same speed.
# (benchmarks/results/paired-reach-w384-eo[-seed1]-numpy-{200,val200}.json; docs/results.md, "Narrow students on
# every task".) The same states did not help Push-T's student (paired-pusht-w384-lr1e3-15k-eo*). In the eval loop on a
# quiet machine: 0.36-0.42 ms against MPD's 4.07-4.28 ms, 11.4x in median (eval-latency-numpy-reach-w384-eo.json).
# `fodmp run recipes/metaworld-reach-w384-eo.yaml` (2026-12-16, beside metaworld-reach-w384.yaml's data and teachers)
# recorded the same rollouts and re-made the seed-0 student bit for bit: every tensor of its model and policy files equal.
extends: metaworld-reach-w384.yaml
distill:
  run_dir: runs/{name}/student-w384-eo
  endpoint_rollouts: {episodes: 200, seed: 1200000}
