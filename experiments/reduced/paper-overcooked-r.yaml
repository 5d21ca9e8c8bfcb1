# paper-overcooked at reduced scale (experiments/paper-overcooked.yaml is the full protocol):
# both layouts, both protocol variants, five seeds, every method. Test episodes per seed
# 240 -> 48 (12 per type in v1, 4 per ordered transition in v2), epochs 50 -> 15; the training
# set keeps the full matrix's size.
name: paper-overcooked-r
description: paper-overcooked at reduced scale (48 test episodes per seed, 15 epochs)
seeds: [0, 1, 2, 3, 4]
episodes_per_seed: 48
horizon: 200
training: {train_episodes: 240, val_episodes: 48, epochs: 15}
openloop: {episodes: 24}  # open-loop scoring episodes per condition and seed (`operating`)
domains:
  - {name: overcooked, label: Cramped-1, protocol: v1, options: {layout: cramped_room}}
  - {name: overcooked, label: Asym.-1, protocol: v1, options: {layout: asymmetric_advantages}}
  - {name: overcooked, label: Cramped-2, protocol: v2, switch_window: [80, 130],
     options: {layout: cramped_room}}
  - {name: overcooked, label: Asym.-2, protocol: v2, switch_window: [80, 130],
     options: {layout: asymmetric_advantages}}
detectors:
  - name: ua-tom
  - name: transformer
  - name: gru
  - name: oracle
  - name: no-detect
tables: [overcooked, cooking, operating]
figures: [heatmap, operating]
