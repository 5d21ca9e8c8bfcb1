# Tuning check for issue 18 (not a paper matrix): at the paper's training size (240 / 48
# training episodes, 50 epochs), do the reference detectors GRU and Transformer reach the
# paper's detection levels on the ManiSkill domain? Seeds >= 1000 only: the domain's partner
# types are tuned on these, never on the paper matrices' seeds (docs/fidelity.md).
name: tuning-maniskill
description: GRU and Transformer at the paper's training size on tuning seeds
db: results/tuning.db
seeds: [1000]
episodes_per_seed: 192
horizon: 200
switch_window: [30, 100]
training:
  train_episodes: 240
  val_episodes: 48
  epochs: 50
calibration: {tolerance: 3}
openloop: {episodes: 96}  # threshold-free detection at fixed false-alarm rates (`operating`)
domains:
  - name: maniskill
detectors:
  - name: gru
  - name: transformer
tables:
  - {name: perseed, tolerances: [3, 5]}
  - operating
