# Issue 32's third candidate distill default (D3), for benchmarks/distill_default.py --candidate: D2
# (distill-d2.yaml) at the teacher's learning rate, 1e-3 rather than distillation's 3e-4. The narrow students
# underfit the teacher's map on their own training windows, and on Push-T 1e-3 was what brought the 384-wide
# student within 5 points of MPD (docs/results.md, "Narrow students on every task"), where D1 and D2 missed by
# 7-11 points at 3e-4. docs/results.md, "One distillation default".
extends: distill-d2.yaml
distill:
  optim: {lr: 1.0e-3}
