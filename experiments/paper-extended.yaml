# Extended evaluation (Sec. "Adaptation quality under extended episodes"): 300-step episodes,
# ten seeds. UA-ToM (MS) is trained on ManiSkill; "UA-ToM" is trained on Overcooked and
# evaluated zero-shot on ManiSkill (the Overcooked entry is only its training source). Feeds
# Table "adaptation" and Figures "crt" and "adaptation" (listed at the end). The adapter
# blends strategies by belief, the smooth revision the paper credits for UA-ToM's low
# close-range time. Traces keep no embeddings: nothing built from this matrix reads them.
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
  - name: overcooked
    label: overcooked-source
    evaluate: false          # only the training source of the zero-shot UA-ToM
    protocol: v1
    options: {layout: cramped_room}
detectors:
  - name: oracle
    adapter: {name: belief, params: {mode: switch}}
  - name: context-conditioned
  - name: ua-tom
    label: UA-ToM (MS)
  - name: mamba
  - name: liam
  - name: ua-tom
    label: UA-ToM
    train_on: overcooked-source
  - name: no-detect
tables: [adaptation]
figures: [crt, adaptation]
