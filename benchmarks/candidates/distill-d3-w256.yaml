# Issue 32: D3 (distill-d3.yaml) with a 256-wide student and starting point, for the width question: the
# 384-wide default plans 7.5x faster than MPD on MetaWorld (short of the 10x goal), where 256-wide students
# read 10.5-15.9x before D3's terms existed. Measured on peg-insert-side: within 5 points of MPD but
# 7.0-8.4x, no faster than 384 in the eval loop; not taken. docs/results.md, "One distillation default: push and
# hammer, catch in simulated time, a 256-wide student on peg-insert-side".
extends: distill-d3.yaml
distill:
  network: {kind: mlp, width: 256, depth: 3, dropout: 0.0}
  init_teacher:
    run_dir: runs/{name}/teacher-w256
