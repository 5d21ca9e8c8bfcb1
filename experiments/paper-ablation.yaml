# Cross-domain ablation (Table "Ablation"): each UA-ToM pathway removed in turn. ManiSkill is
# scored by open-loop switch F1 (single seed, as in the paper), Overcooked Cramped Room by
# closed-loop latency. The ablation table's deltas are to "Full UA-ToM" in each domain.
# Open loop on ManiSkill: the `fixed` adapter keeps the ego on its initial strategy whatever the
# alarms, so every ablated model is scored on the same episodes (No-Detect's), not on episodes
# its own alarms steered; Overcooked keeps the matrix's closed-loop belief adapter.
name: paper-ablation
description: UA-ToM ablations on ManiSkill (F1) and Overcooked Cramped Room (latency)
seeds: [0]
episodes_per_seed: 240
horizon: 200
switch_window: [30, 100]
training: {train_episodes: 240, val_episodes: 48, epochs: 50}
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
