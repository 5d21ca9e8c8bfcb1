# What the reduced scale's epoch cut costs (issue 13): paper-main-r's five seeds, UA-ToM and
# two other methods trained at the paper's size (240 training episodes, 50 epochs) instead of
# 15 epochs, on the very test episodes paper-main-r plays (a paired comparison: `regime table
# --table paired --matrix paper-main-fullfit` sets them side by side). The issue asks for
# seed 0; all five make the difference a mean over seeds, not one draw. Seed 0 alone took
# 5 min 44 s on 2 cores here (the runs table of the committed results.db).
name: paper-main-fullfit
description: paper-main-r's UA-ToM, Transformer and GRU at the paper's training size (50 epochs)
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
tolerances: [3, 5]
