# paper-extended at reduced scale (experiments/paper-extended.yaml is the full protocol): 300-step
# test episodes, ten seeds, every method of the full matrix. Test episodes per seed 240 -> 48,
# epochs 50 -> 15, as in paper-main-r. The learned detectors train on paper-main-r's 200-step
# open-loop episodes ("the same partner types and transition structure", Sec. "Experimental
# Setup"; the paper does not say what the extended runs trained on): the `maniskill` entry
# below is paper-main-r's domain exactly, so seeds 0-4 reuse paper-main-r's datasets and
# checkpoints and seeds 5-9 train on the same protocol (docs/fidelity.md).
name: paper-extended-r
description: paper-extended at reduced scale (48 test episodes per seed, 15 epochs, trained on 200-step episodes)
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
episodes_per_seed: 48
horizon: 300
switch_window: [30, 100]
traces: {episodes: 24, embeddings: 0}
training: {train_episodes: 240, val_episodes: 48, epochs: 15}
adapter: {name: belief, params: {mode: blend}}
domains:
  - {name: maniskill, horizon: 200, evaluate: false}   # paper-main-r's training domain
  - {name: maniskill, label: maniskill-300}
detectors:
  - name: oracle
    adapter: {name: belief, params: {mode: switch}}
  - {name: context-conditioned, train_on: maniskill}
  - {name: ua-tom, label: UA-ToM (MS), train_on: maniskill}
  - {name: mamba, train_on: maniskill}
  - {name: liam, train_on: maniskill}
  - name: no-detect
tables: [adaptation]
figures: [crt, adaptation]
