# What the reduced scale's epoch cut costs (issue 13): every learned method of paper-main-r on
# its five seeds, trained at the paper's size (240 training episodes, 50 epochs) instead of
# 15 epochs, on the very test episodes paper-main-r plays (a paired comparison: `regime table
# --table paired --matrix paper-main-fullfit` sets them side by side). The issue asks for
# seed 0 of UA-ToM and two others; all seeds make the difference a mean over seeds, all
# methods say whether the ranking moves. The runs table of the committed results.db holds
# each run's time (UA-ToM, Transformer, GRU first; the other five added after).
name: paper-main-fullfit
description: paper-main-r's learned methods at the paper's training size (50 epochs)
seeds: [0, 1, 2, 3, 4]
episodes_per_seed: 48
horizon: 200
switch_window: [30, 100]
traces: {episodes: 0}
training: {train_episodes: 240, val_episodes: 48, epochs: 50}
calibration: {tolerance: 3}
openloop: {episodes: 48}  # paper-main-r's open-loop scoring episodes (`operating`)
domains:
  - name: maniskill
detectors:
  - name: ua-tom
  - name: transformer
  - name: gru
  - name: context-conditioned
  - name: mamba
  - name: liam
  - name: bocpd
  - name: btom
tolerances: [3, 5]
