# Push-T's 384-wide student (pusht-w384.yaml) distilled at learning rate 1e-3 instead of 3e-4. The narrow Push-T
# students underfit the teacher's noise-to-plan map even on their own training windows (docs/results.md, "Narrow students on
# every task", benchmarks/results/consistency-pusht-narrow-train.json), so a larger step was tried; it was the only
# setting tried for this reason. The data, the 512-wide teacher and the 384-wide starting point are pusht-w384.yaml's.
#   fodmp run recipes/pusht-w384-lr1e3.yaml
# Made (2026-12-15) with `fodmp distill recipes/pusht-w384.yaml --set distill.optim.lr=1e-3 --out
# runs/pusht/student-w384-lr1e3`, the same distill stage: 88.7% on the 300 held-out seeds against MPD's 89.7% (-1.0
# points, p = 0.78) and 88.3% on the 300 fresh ones against 93.0% (-4.7, p = 0.06), so within 5 points on both, at
# pusht-w384.yaml's speed (same network: 13.5-13.8x warm, 9.1-10.7x taking turns, 10.3-10.5x in the eval loop).
# (benchmarks/results/paired-pusht-w384-lr1e3-{300,val300}.json.)
# A second run under seed 1 (same starting point) read 85.0% held out (-4.7) and 90.0% fresh (-3.0): within 5 points
# on both again, by 0.3 held out (paired-pusht-w384-lr1e3-seed1-{300,val300}.json; docs/results.md, "Narrow students").
# `fodmp run recipes/pusht-w384-lr1e3.yaml` (2026-12-15, beside pusht-w384.yaml's data and teachers) re-made the
# student bit for bit: the same weights as the run above. Re-evaluated with the numpy planner: 88.7% against MPD's
# 90.0% held out (-1.3) and 88.7% against 93.7% fresh (-5.0, on the line; paired-pusht-w384-lr1e3-numpy-*.json).
# Distilled for 15000 steps instead (pusht-w384-lr1e3-15k.yaml): 0.8 points better on both seed sets averaged over
# two runs each, not significantly; that recipe is the narrow set's Push-T student now.
extends: pusht-w384.yaml
distill:
  run_dir: runs/{name}/student-w384-lr1e3
  optim: {lr: 1.0e-3}
