# Overcooked cross-domain reliability (Sec. "Cross-domain reliability (Overcooked)", Table
# "Detection reliability across Overcooked layouts"): two layouts x two protocol variants
# (v1: warm-up then divergence at t_div ~ U[30, 50]; v2: a later mid-episode switch; see
# docs/fidelity.md), UA-ToM vs Transformer vs GRU, five seeds. Table "overcooked" (floor and CV)
# and "cooking" (soups before and after the change), listed at the end.
name: paper-overcooked
description: Overcooked cramped room and asymmetric advantages, v1 and v2, five seeds
seeds: [0, 1, 2, 3, 4]
episodes_per_seed: 240
horizon: 200
training: {train_episodes: 240, val_episodes: 48, epochs: 50}
openloop: {episodes: 48}  # open-loop scoring episodes per condition and seed (`operating`)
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
