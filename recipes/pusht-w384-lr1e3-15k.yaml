# Push-T's 384-wide student at learning rate 1e-3 (pusht-w384-lr1e3.yaml) distilled for 15000 steps instead of 9000,
# the one combination of the two settings tried for the narrow Push-T students' underfit (docs/results.md, "Narrow
# students on every task") that had not been tried. The data, the 512-wide teacher and the 384-wide starting point
# are pusht-w384.yaml's; distill takes ~75 minutes on one core of this machine (9000 steps: ~45).
#   fodmp run recipes/pusht-w384-lr1e3-15k.yaml
# Made (2026-12-15) as two runs of this distill stage, seeds 0 and 1, from the same starting point (`fodmp distill
# recipes/pusht-w384-lr1e3.yaml --set seed=S --set distill.steps=15000 --set distill.init_teacher=null --set
# distill.init_from=runs/pusht/teacher-w384 --out ...`), evaluated with the numpy planner on Push-T's 300 held-out
# and 300 fresh seeds. Against MPD's 90.0% and 93.7%: 88.3% held out (-1.7, p = 0.53) and 90.3% fresh (-3.3,
# p = 0.15) for seed 0, 87.7% (-2.3) and 89.3% (-4.3, p = 0.04) for seed 1. Averaged over the two runs that is 0.8
# points above the 9000-step recipe's two runs on both seed sets (88.0 against 87.2 held out, 89.8 against 89.0
# fresh); no single run differs significantly from its 9000-step twin (p >= 0.42). The same network, so the same
# speed: 12.0x MPD in the eval loop (benchmarks/results/paired-pusht-w384-lr1e3-15k[-seed1]-numpy-{300,val300}.json).
# `fodmp run recipes/pusht-w384-lr1e3-15k.yaml` (2026-12-15, beside pusht-w384.yaml's data and teachers) re-made the
# seed-0 student bit for bit: every tensor of its model and policy files equal.
extends: pusht-w384-lr1e3.yaml
distill:
  run_dir: runs/{name}/student-w384-lr1e3-15k
  steps: 15000
