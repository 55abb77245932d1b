# Issue 32's fourth candidate distill default (D4), for benchmarks/distill_default.py --candidate: D3
# (distill-d3.yaml) distilled for as many steps as its teacher trained (distill.steps = teacher.steps: Push-T
# 15000, catch 4000), the default student's rule (the MetaWorld base keeps its 3000, where D4 is D3). An overlay
# cannot read teacher.steps, and distill_default.py takes no --set: with the default student's rule a recipe
# that leaves distill.steps unset gets it; before it, `fodmp distill ... --set distill.steps=15000` on Push-T.
# Measured: Push-T D4 is D3 within chance (docs/results.md, "One distillation default: D4 on Push-T").
extends: distill-d3.yaml
