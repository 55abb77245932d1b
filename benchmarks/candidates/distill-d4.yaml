# Issue 32's fourth candidate distill default (D4), for benchmarks/distill_default.py --candidate: D3
# (distill-d3.yaml) distilled for as many steps as its teacher trained (distill.steps = teacher.steps: Push-T 15000,
# MetaWorld and catch 4000), the length at which the narrow Push-T students' spread between runs shrank and their
# margin on the 5-point line grew (docs/results.md, "Push-T at lr 1e-3 for 15000 steps"). An overlay cannot read
# teacher.steps, and distill_default.py takes no --set: `fodmp distill ... --set distill.steps=15000` on Push-T,
# and for the MetaWorld tasks an overlay that extends this one with `distill: {steps: 4000}`.
# docs/results.md, "One distillation default".
extends: distill-d3.yaml
