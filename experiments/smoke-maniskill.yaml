# ManiSkill shared-workspace smoke run: no-detection vs oracle on a few short episodes of the
# real simulator (two Panda arms, four partner types, one switch at t_s ~ U[30, 100]).
# 12 episodes = each of the 12 ordered transitions once. About a minute on 2 cores.
name: smoke-maniskill
description: ManiSkill shared workspace smoke test (no-detect vs oracle)
db: results/smoke-maniskill.db
seeds: [0]
episodes_per_seed: 12
horizon: 120
switch_window: [30, 60]
domains:
  - name: maniskill
detectors:
  - name: no-detect
  - name: oracle
traces:
  episodes: 2
