# Overcooked smoke run: two layouts x the two protocol variants, no-detection and oracle.
# v1 = shared cooperative warm-up, then divergence into a type at t_div ~ U[30, 50] (scored);
# v2 = divergence, then a mid-episode switch to another type at t_s ~ U[switch_window] (scored).
# See docs/fidelity.md (overcooked). A few minutes on 2 cores.
name: smoke-overcooked
description: Overcooked domain smoke test (cramped room, asymmetric advantages; v1, v2)
db: results/smoke-overcooked.db
seeds: [0, 1]
episodes_per_seed: 12  # v1 cycles the 4 types, v2 the 12 transitions (by episode index)
horizon: 150
domains:
  - name: overcooked
    label: Cramped-v1
    protocol: v1
    options: {layout: cramped_room}
  - name: overcooked
    label: Asym-v1
    protocol: v1
    options: {layout: asymmetric_advantages}
  - name: overcooked
    label: Cramped-v2
    protocol: v2
    switch_window: [80, 110]
    options: {layout: cramped_room}
  - name: overcooked
    label: Asym-v2
    protocol: v2
    switch_window: [80, 110]
    options: {layout: asymmetric_advantages}
detectors:
  - name: no-detect
  - name: oracle
traces:
  episodes: 2
