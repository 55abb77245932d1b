# MetaWorld door-open-v3: 50 scripted-expert demonstrations, ProDMP over the commanded end-effector set-point
# plus gripper (4 DoF), evaluated on 50 held-out episode seeds.
name: metaworld-door-open
seed: 0
env:
  name: metaworld
  task: door-open-v3
  max_episode_steps: 500
decoder:
  name: prodmp
data:
  path: runs/{name}/data.zarr
  episodes: 50
horizon:
  obs: 2
  pred: 16
  act: 8
eval:
  episodes: 50
# Sized for a 2-core CPU: ~13 optimizer steps/s on one thread, so ~5 minutes of teacher training.
teacher:
  steps: 4000
  batch_size: 256
  # Dropout 0.05, chosen on 200 seeds apart from the eval's (1100000-1100199): MPD 99.5% against 93.5% without it,
  # FODMP 97.0% against 95.0%. Without it both failed on the same initial states, pressing into the door beside
  # its handle. (It does not carry over: peg-insert-side's MPD read 87.5% with it against 95.5%.)
  network: {kind: mlp, width: 512, depth: 3, dropout: 0.05}
  sampler: euler
  sampler_steps: 10
distill:
  steps: 3000
  # The teacher's shape, initialised from its weights, without its dropout (as recipes/pusht.yaml).
  network: {kind: mlp, width: 512, depth: 3, dropout: 0.0}
  # The endpoint term at the teacher's own closed-loop states: `fodmp run` records 60 of its episodes (seeds
  # 1200000-1200059, apart from every eval's) as a stage before distill. FODMP 100% on the choosing seeds and on the
  # held-out ones, against 97.0% and 96.0% without the term; with the demonstrations' states jittered instead
  # (endpoint_obs_noise 0.1, as Push-T) 96.5% on the choosing seeds.
  endpoint_weight: 1.0
  endpoint_rollouts: {episodes: 60, seed: 1200000}
