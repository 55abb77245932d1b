# Issue 32's second candidate distill default (D2), for benchmarks/distill_default.py --candidate: D1 (distill-d1.yaml)
# with the endpoint term's observations jittered by half of each dimension's within-episode spread
# (distill.endpoint_obs_noise_scale: motion): Push-T's measured 0.1 where everything moves (spread ~0.2), nothing
# on what stays put within an episode (reach's and dial-turn's goals), which uniform jitter cost reach.
# Measured (docs/results.md, "One distillation default"): level with MPD on reach, dial-turn and door-open,
# -9.7 on Push-T.
extends: distill-d1.yaml
distill:
  endpoint_obs_noise: 0.5
  endpoint_obs_noise_scale: motion
