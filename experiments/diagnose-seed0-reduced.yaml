# diagnose-seed0.yaml at the reduced training size of the showcase (96 training / 24
# validation episodes, 30 epochs): the same test and open-loop scoring episodes, so the two
# side by side say what cutting the training size costs (issue 13 item 3). The figures are in
# docs/fidelity.md ("Why UA-ToM trails").
name: diagnose-seed0-reduced
description: paper-main seed 0 at the reduced training size (96 / 24 episodes, 30 epochs)
db: results/diagnose.db
seeds: [0]
episodes_per_seed: 48
horizon: 200
switch_window: [30, 100]
traces: {episodes: 0}
training: {train_episodes: 96, val_episodes: 24, epochs: 30}  # the showcase's size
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
