# paper-ablation at reduced scale (experiments/paper-ablation.yaml is the full protocol): every
# ablated pathway in both domains, the paper's single seed. Test episodes 240 -> 48, epochs
# 50 -> 15; the ManiSkill entry is paper-main-r's training domain, so Full UA-ToM's ManiSkill
# fit is paper-main-r's seed-0 checkpoint.
name: paper-ablation-r
description: UA-ToM ablations at reduced scale (48 test episodes, 15 epochs)
seeds: [0]
episodes_per_seed: 48
horizon: 200
switch_window: [30, 100]
training: {train_episodes: 240, val_episodes: 48, epochs: 15}
domains:
  - {name: maniskill, adapter: {name: fixed}}
  - {name: overcooked, label: Cramped, protocol: v1, options: {layout: cramped_room}}
detectors:
  - {name: ua-tom, label: Full UA-ToM}
  - {name: ua-tom, label: "- Hier. Pred. Error", params: {prediction_error: false}}
  - {name: ua-tom, label: "- Causal Attention", params: {causal_attention: false}}
  - {name: ua-tom, label: "- Selective SSM", params: {selective_ssm: false}}
  - {name: ua-tom, label: "- Contrastive Memory", params: {contrastive_memory: false}}
  - {name: ua-tom, label: "- Integration Layer", params: {integration_layer: false}}
tables:
  - {name: ablation, params: {reference: Full UA-ToM}}
