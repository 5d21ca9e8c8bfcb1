# Issue 9 item 13 (why UA-ToM trails) and issue 13 item 3 (what the cut costs): seed 0 of
# paper-main at the paper's training size (240 training / 48 validation episodes, 50 epochs)
# for UA-ToM and two other methods with the controls, closed-loop test episodes (4 per
# transition) and open-loop scoring episodes for the threshold-free `operating` table. The
# same domain, seed and training section as paper-main, so its datasets and checkpoints are
# those of `regime bench diagnose experiments/paper-main.yaml` and of paper-main itself.
# diagnose-seed0-reduced.yaml is the same at the reduced training size. docs/fidelity.md
# ("Why UA-ToM trails") has the figures.
name: diagnose-seed0
description: paper-main seed 0 at the paper's training size, UA-ToM, GRU, Mamba
db: results/diagnose.db
seeds: [0]
episodes_per_seed: 48
horizon: 200
switch_window: [30, 100]
traces: {episodes: 0}
training: {train_episodes: 240, val_episodes: 48, epochs: 50}
calibration: {tolerance: 3}
openloop: {episodes: 48}
domains:
  - name: maniskill
detectors:
  - name: ua-tom
  - name: mamba
  - name: gru
  - name: oracle
  - name: no-detect
tables:
  - {name: perseed, tolerances: [3, 5]}
  - full
  - operating
figures: [operating]
