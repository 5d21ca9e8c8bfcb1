# The paper's main ManiSkill protocol (Sec. "Experimental Setup"): ten methods, five seeds,
# 240 episodes per seed balanced over the 12 ordered transitions (20 each), 200-step episodes,
# one switch at t_s ~ U[30, 100]. Feeds the tables and figures listed at the end (24 traced
# episodes per cell, the paper's dynamics figure averages 24); `regime reproduce` builds them
# from this matrix's cells alone.
# Full size: 12,000 test episodes plus training data; hours on 2 CPU cores (use --workers).
name: paper-main
description: ManiSkill shared workspace, 10 methods x 5 seeds x 240 episodes
seeds: [0, 1, 2, 3, 4]
episodes_per_seed: 240
horizon: 200
switch_window: [30, 100]
traces: {episodes: 24}
training:
  train_episodes: 240      # 20 per transition, disjoint seeds from validation and test
  val_episodes: 48
  epochs: 50
calibration: {tolerance: 3}
# open-loop scoring episodes per seed (4 per transition, seeds of their own) for the
# threshold-free `operating` table and figure (not in the paper; docs/metrics.md)
openloop: {episodes: 48}
domains:
  - name: maniskill
detectors:
  - name: context-conditioned
  - name: ua-tom
  - name: mamba
  - name: transformer
  - name: liam
  - name: bocpd
  - name: gru
  - name: btom
  - name: oracle
  - name: no-detect
tables:
  - {name: perseed, tolerances: [3, 5]}
  - benefit
  - full
  - separability
  - operating
  - inference              # reproduce runs the latency benchmark of these detectors first
figures: [teaser, heatmap, dynamics, operating]
