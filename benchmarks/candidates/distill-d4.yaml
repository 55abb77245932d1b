# Issue 32's fourth candidate distill default (D4), for benchmarks/distill_default.py --candidate: D3
# (distill-d3.yaml) distilled for as many steps as its teacher trained (distill.steps = teacher.steps: Push-T 15000,
# MetaWorld and catch 4000), the length at which the narrow Push-T students' spread between runs shrank and their
# margin on the 5-point line grew (docs/results.md, "Push-T at lr 1e-3 for 15000 steps"). An overlay cannot read
# teacher.steps, so a run sets it: --set distill.steps=TEACHER_STEPS. docs/results.md, "One distillation default".
extends: distill-d3.yaml
