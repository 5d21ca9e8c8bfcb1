# Extended evaluation (Sec. "Adaptation quality under extended episodes"): 300-step episodes,
# ten seeds. Feeds Table "adaptation" and Figures "crt" and "adaptation" (listed at the end).
# The adapter blends strategies by belief, the smooth revision the paper credits for UA-ToM's
# low close-range time. Traces keep no embeddings: nothing built from this matrix reads them.
#
# The paper's second UA-ToM row (trained on Overcooked, evaluated zero-shot on ManiSkill) is
# left out: with state backbones the two domains share no feature space, and Overcooked's
# discrete 6-action space and 5 types give ManiSkill no trained action embedding, action
# decoder or type head, so that row would measure freshly initialised weights
# (docs/fidelity.md, "Cross-domain"). A zero-shot probe is still possible with
# `train_on: <label>` and `params: {fresh_heads: true}`.
name: paper-extended
description: ManiSkill 300-step episodes, ten seeds, adaptation quality
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
episodes_per_seed: 240
horizon: 300
switch_window: [30, 100]
traces: {episodes: 24, embeddings: 0}
training: {train_episodes: 240, val_episodes: 48, epochs: 50}
adapter: {name: belief, params: {mode: blend}}
domains:
  - name: maniskill
detectors:
  - name: oracle
    adapter: {name: belief, params: {mode: switch}}
  - name: context-conditioned
  - name: ua-tom
    label: UA-ToM (MS)
  - name: mamba
  - name: liam
  - name: no-detect
tables: [adaptation]
figures: [crt, adaptation]
