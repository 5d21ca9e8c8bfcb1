# paper-main at reduced scale (experiments/paper-main.yaml is the full protocol): every method,
# seed and transition of the paper's main ManiSkill protocol, scaled so that the four reduced
# matrices finish in about 2.5 hours on 2 CPU cores (`regime reproduce --scale reduced
# --workers 2`). Cuts, in this order (docs/fidelity.md, "Reduced-scale reproduction"):
# test episodes per seed 240 -> 48 (4 per ordered transition), epochs 50 -> 15; the training
# set keeps the paper's size (240 episodes, 48 validation). Projected cost: docs/cost.md.
name: paper-main-r
description: paper-main at reduced scale (48 test episodes per seed, 15 epochs)
seeds: [0, 1, 2, 3, 4]
episodes_per_seed: 48
horizon: 200
switch_window: [30, 100]
traces: {episodes: 24}
training:
  train_episodes: 240      # 20 per transition, disjoint seeds from validation and test
  val_episodes: 48
  epochs: 15
calibration: {tolerance: 3}
# open-loop scoring episodes per seed (4 per transition, as paper-main) for the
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
