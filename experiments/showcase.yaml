# What the committed results.db holds until a full reproduction replaces it: a small real run
# of both domains, so `regime table` and `regime plot` work on a fresh clone. ManiSkill with all
# ten methods plus two UA-ToM ablations; Overcooked Cramped Room in both protocol variants with
# the methods of the paper's Overcooked table. Two seeds, 24 test episodes per seed, detectors
# trained on 96 open-loop episodes for 30 epochs (the paper: 5-10 seeds, 240 episodes,
# 50 epochs). About 15-20 minutes on 2 CPU cores with --workers 2.
name: showcase
description: Both domains, small real run (two seeds, 24 episodes per seed)
db: results.db
seeds: [0, 1]
episodes_per_seed: 24
horizon: 200
switch_window: [30, 100]
traces: {episodes: 1}
training: {train_episodes: 96, val_episodes: 24, epochs: 30}
openloop: {episodes: 24}  # open-loop scoring episodes per domain and seed (`operating`)
domains:
  - name: maniskill
  - {name: overcooked, label: Cramped-1, protocol: v1, options: {layout: cramped_room}}
  - {name: overcooked, label: Cramped-2, protocol: v2, switch_window: [80, 130],
     options: {layout: cramped_room}}
detectors:
  - name: context-conditioned
  - name: ua-tom
  - {name: ua-tom, label: "- Hier. Pred. Error", params: {prediction_error: false}}
  - {name: ua-tom, label: "- Causal Attention", params: {causal_attention: false}}
  - name: mamba
  - name: transformer
  - name: liam
  - name: bocpd
  - name: gru
  - name: btom
  - name: oracle
  - name: no-detect
