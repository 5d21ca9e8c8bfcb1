# The README's main job: a small real run of the paper's main comparison on the ManiSkill
# shared workspace (two Panda arms, four partner types, one switch per episode), ending with
# the per-seed hard-detection table. Two seeds x 24 test episodes (each ordered transition
# twice); learned detectors train on 96 open-loop episodes for 30 epochs (the paper: 240 and
# 50, see experiments/paper-main.yaml). About 5 minutes on 2 CPU cores with --workers 2
# (4 min 14 s measured on this project's quiet 2-core VM with an empty REGIME_CACHE, after
# setup: `time regime run experiments/quickstart.yaml --workers 2 --table perseed`).
# It writes its own db, so running it never changes the committed results.db.
name: quickstart
description: ManiSkill, no-detect / oracle / GRU / UA-ToM, two seeds
db: results/quickstart.db
seeds: [0, 1]
episodes_per_seed: 24
horizon: 200
switch_window: [30, 100]
traces: {episodes: 2}
training: {train_episodes: 96, val_episodes: 24, epochs: 30}
domains:
  - name: maniskill
detectors:
  - name: no-detect
  - name: oracle
  - name: gru
  - name: ua-tom
tolerances: [3, 5]
