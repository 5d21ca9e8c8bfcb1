# The paper's numbers, transcribed once from ../shared/paper/ua-tom-belief-dynamics.tex (UA-ToM,
# "Belief Dynamics for Detecting Behavioral Shifts in Safe Collaborative Manipulation").
# tests/test_report.py checks every table row, every quoted figure and every claim's quote
# against the .tex when it is present. `regime report` reads this file; claims.yaml says what is
# compared and how.
#
# Values: a number; "m ± s" (mean ± sd, as printed); null where the paper prints "---"; any other
# string as printed. Rows are in the paper's order, values in the order of `columns`.
# `ours` (not the paper's) says which of our tables and matrices each paper table is set beside:
# `table` a registered table (regime table --table NAME), `matrix` the stored matrix, `key` the
# column naming our rows, `rows` paper row -> our row (fnmatch pattern; default: `methods`
# below, else the paper's name), `columns` paper column -> our column (default: the same name),
# `variants` extra row filters (one comparison row each).

source: ua-tom-belief-dynamics.tex

# Paper row names -> our detector labels in the paper matrices (Sec. "Baselines").
methods:
  Oracle: oracle
  Ctx-Cond.: context-conditioned
  UA-ToM: ua-tom
  Mamba: mamba
  Transformer: transformer
  LIAM: liam
  BOCPD: bocpd
  GRU: gru
  BToM: btom
  No-Detect: no-detect
  No Detection: no-detect

# The paper's protocol per matrix (null: the paper does not say). Sec. "Experimental Setup":
# "240 episodes per seed across 12 transition types, totaling 1200 episodes over five seeds",
# 200-step episodes; extended: "300-step episodes across ten seeds"; Sec. "Training objective":
# "50 epochs"; Table tab:overcooked: "five seeds"; Table tab:ablation: "single-seed" (ManiSkill).
# methods: the rows of the matrix's table (paper-main: "ten detection methods").
protocols:
  paper-main: {methods: 10, seeds: 5, episodes_per_seed: 240, horizon: 200,
               train_episodes: null, epochs: 50}
  paper-extended: {methods: 7, seeds: 10, episodes_per_seed: null, horizon: 300,
                   train_episodes: null, epochs: 50}
  paper-overcooked: {methods: 3, seeds: 5, episodes_per_seed: null, horizon: null,
                     train_episodes: null, epochs: 50}
  paper-ablation: {methods: 6, seeds: 1, episodes_per_seed: null, horizon: null,
                   train_episodes: null, epochs: 50}

tables:
  benefit:
    label: tab:benefit
    section: Results, "Detection reduces collisions"
    title: Effect of regime-switch detection on post-switch collisions (5 seeds)
    columns: [Post-Switch Collisions]
    rows:
      No detection: ["2.34 ± 0.40"]
      Detection (mean across methods): ["1.11 ± 0.12"]
      Reduction: [52]
    ours:
      table: benefit
      matrix: paper-main
      key: Condition
      rows: {Detection (mean across methods): "Detection (mean across *"}

  perseed:
    label: tab:perseed
    section: Results, "Detection reliability across seeds"
    title: Hard detection rate (%) per seed at ±3
    tolerance: 3
    columns: [S0, S1, S2, S3, S4, Mean, R]
    rows:
      Ctx-Cond.: [86.8, 87.8, 85.5, 87.5, 82.8, 86.1, 0.94]
      UA-ToM: [85.3, 83.5, 89.2, 87.3, 83.0, 85.7, 0.93]
      Mamba: [85.5, 85.0, 87.3, 85.2, 81.8, 85.0, 0.94]
      Transformer: [83.3, 83.3, 82.8, 83.8, 79.2, 82.5, 0.95]
      LIAM: [62.3, 56.8, 61.0, 63.8, 68.2, 62.4, 0.83]
      BOCPD: [60.8, 56.7, 60.8, 59.5, 52.8, 58.1, 0.87]
      GRU: [35.7, 37.8, 27.3, 31.8, 33.3, 33.2, 0.72]
      BToM: [33.8, 30.2, 33.8, 29.3, 24.7, 30.4, 0.73]
    ours: {table: perseed, matrix: paper-main, key: Method}

  full:
    label: tab:full
    section: Results, "Aggregated closed-loop performance" and "Latency"
    title: Closed-loop performance over five seeds (1200 episodes)
    tolerance: 3
    columns: [Latency, Post-Sw. Coll., Total Coll.]
    rows:
      Oracle: ["1.0 ± 0.0", "1.07 ± 0.58", "2.69 ± 1.02"]
      UA-ToM: ["9.9 ± 0.8", "1.01 ± 0.39", "2.66 ± 0.52"]
      Ctx-Cond.: ["9.4 ± 1.1", "1.10 ± 0.61", "2.64 ± 0.73"]
      Transformer: ["10.5 ± 1.3", "1.29 ± 0.48", "3.35 ± 1.10"]
      Mamba: ["10.6 ± 1.0", "1.11 ± 0.24", "3.20 ± 0.51"]
      LIAM: ["11.0 ± 0.6", "0.99 ± 0.28", "2.46 ± 0.36"]
      BOCPD: ["11.9 ± 0.8", "1.06 ± 0.45", "2.96 ± 0.68"]
      GRU: ["12.4 ± 0.5", "1.15 ± 0.47", "2.62 ± 0.41"]
      BToM: ["12.5 ± 0.9", "1.20 ± 0.73", "2.72 ± 1.17"]
      No-Detect: ["86.2 ± 1.1", "2.34 ± 0.40", "3.96 ± 0.52"]
    ours: {table: full, matrix: paper-main, key: Method}

  adaptation:
    label: tab:adaptation
    section: Results, "Adaptation quality under extended episodes"
    title: Extended evaluation (300 steps, 10 seeds)
    tolerance: 3
    columns: [Det%, Post-Coll., CRT, Total Coll.]
    rows:
      Oracle: [100.0, "2.6 ± 0.7", "5.3 ± 0.9", "7.1 ± 1.0"]
      Ctx-Cond.: ["98.6 ± 0.4", "2.1 ± 0.6", "4.9 ± 1.0", "5.2 ± 1.3"]
      UA-ToM (MS): ["97.5 ± 0.9", "2.6 ± 0.7", "4.8 ± 1.1", "5.9 ± 1.4"]
      Mamba: ["98.5 ± 0.4", "3.5 ± 0.9", "7.0 ± 0.7", "7.0 ± 1.4"]
      LIAM: ["97.3 ± 0.7", "3.4 ± 0.5", "13.4 ± 1.5", "7.1 ± 0.9"]
      UA-ToM: ["95.1 ± 0.8", "2.7 ± 0.6", "9.2 ± 1.8", "6.4 ± 1.1"]
      No Detection: [0.0, "2.4 ± 0.5", "5.0 ± 0.9", "6.7 ± 0.9"]
    ours:
      table: adaptation
      matrix: paper-extended
      key: Method
      # experiments/paper-extended.yaml labels the in-domain and the zero-shot UA-ToM so
      rows: {UA-ToM (MS): UA-ToM (MS), UA-ToM: UA-ToM}

  overcooked:
    label: tab:overcooked
    section: Results, "Cross-domain reliability (Overcooked)"
    title: Detection reliability across Overcooked layouts (floor = mean - sd, %; CV)
    tolerance: 3
    columns: [Cramped-1 Fl., Cramped-1 CV, Asym.-1 Fl., Asym.-1 CV, Cramped-2 Fl.,
              Cramped-2 CV, Asym.-2 Fl., Asym.-2 CV]
    rows:
      UA-ToM: [87, .048, 99, .007, 99, .005, 97, .017]
      Transformer: [83, .049, 99, .006, 97, .013, 97, .013]
      GRU: [57, .208, 86, .061, 92, .033, 90, .033]
    ours:
      table: overcooked
      matrix: paper-overcooked
      key: Method
      # our overcooked table names each column "<domain label> <protocol> floor|CV"
      columns:
        Cramped-1 Fl.: Cramped-1 v1 floor
        Cramped-1 CV: Cramped-1 v1 CV
        Asym.-1 Fl.: Asym.-1 v1 floor
        Asym.-1 CV: Asym.-1 v1 CV
        Cramped-2 Fl.: Cramped-2 v2 floor
        Cramped-2 CV: Cramped-2 v2 CV
        Asym.-2 Fl.: Asym.-2 v2 floor
        Asym.-2 CV: Asym.-2 v2 CV

  separability:
    label: tab:separability
    section: Results, "Representation separability"
    title: Representation analysis (Bhattacharyya distances, silhouette)
    columns: [Min Dist., Mean Dist., Silhouette, Hardest Pair]
    rows:
      BOCPD: [38.1, 322.2, 0.40, Help.–Comp.]
      GRU: [34.5, 127.5, 0.40, Help.–Comp.]
      LIAM: [22.5, 89.0, 0.47, Help.–Comp.]
      Ctx-Cond.: [31.5, 77.1, 0.38, Help.–Block.]
      Mamba: [33.8, 76.2, 0.38, Help.–Block.]
      UA-ToM: [31.9, 74.6, 0.39, Help.–Block.]
      Transformer: [29.9, 68.6, 0.38, Help.–Block.]
      BToM: [12.8, 16.7, 0.17, Help.–Comp.]
      UA-ToM + CM: [41.8, 146.2, 0.52, null]
    ours:
      table: separability
      matrix: paper-main
      key: Method
      rows: {UA-ToM + CM: null}  # the contrastive-memory read-out is not a separate row here

  ablation:
    label: tab:ablation
    section: Results, "Cross-domain ablation"
    title: Ablation, ManiSkill (open-loop F1) and Overcooked (closed-loop latency, Cramped Room)
    tolerance: 3
    columns: [ManiSkill F1, ManiSkill Δ, Overcooked Lat., Overcooked Δ]
    rows:
      Full UA-ToM: [0.558, null, 13.3, null]
      "- Hier. Pred. Error": [0.121, -78, 14.9, +1.6]
      "- Causal Attention": [0.412, -26, 26.4, +13.1]
      "- Selective SSM": [0.479, -14, null, null]
      "- Contrastive Memory": [0.502, -10, 17.5, +4.2]
      "- Integration Layer": [0.531, -5, 13.6, +0.3]
    ours:
      table: ablation
      matrix: paper-ablation
      key: Configuration
      rows: {}  # experiments/paper-ablation.yaml uses the paper's labels
      # our ablation table names each column "<domain label> F1|ΔF1|Lat.|ΔLat."
      columns:
        ManiSkill F1: maniskill F1
        ManiSkill Δ: maniskill ΔF1
        Overcooked Lat.: Cramped Lat.
        Overcooked Δ: Cramped ΔLat.

  inference:
    label: tab:inference
    section: Results, "Inference overhead"
    title: Inference latency (T = 50 window, RTX 6000 Ada)
    columns: [Params, Mean (ms), P99 (ms), Budget]
    rows:
      GRU: [119000, 0.40, 1.94, 0.8]
      LIAM: [215000, 0.62, 2.16, 1.2]
      Transformer: [496000, 0.97, 2.78, 1.9]
      UA-ToM: [992000, 7.41, 10.36, 14.8]
      Ctx-Cond.: [259000, 8.54, 11.10, 17.1]
      Mamba: [261000, 9.27, 11.50, 18.5]
      BOCPD: [226000, 19.36, 28.08, 38.7]
      BToM: [232000, 24.10, 27.75, 48.2]
    ours:
      table: inference
      matrix: null  # `regime bench latency --db` results, not a matrix's cells
      key: Method
      variants: [{Mode: window}, {Mode: stream}]  # the paper's T = 50 window, and streaming

# Figures the paper quotes in its text. `cell` places a figure in one of the tables above or in
# a table of its own (`dynamics`, set beside our `dynamics` table); a figure without a cell is a
# threshold that claims.yaml refers to by its id.
figures:
  reduction:
    value: 52
    section: Results, "Detection reduces collisions"
    quote: corresponding to a 52\% reduction
  pm5_all:
    value: 100
    section: Results, "Detection reliability across seeds"
    quote: At the standard $\pm 5$ tolerance, all methods achieve 100\% and appear equivalent.
  fast_tier:
    value: 82
    section: Results, "Detection reliability across seeds"
    quote: Transformer) maintain $>$82\% across all seeds.
  agent_tier_low:
    value: 58
    section: Results, "Detection reliability across seeds"
    quote: Agent-modeling methods (LIAM, BOCPD) achieve 58--62\%.
  agent_tier_high:
    value: 62
    section: Results, "Detection reliability across seeds"
    quote: Agent-modeling methods (LIAM, BOCPD) achieve 58--62\%.
  slow_tier:
    value: 34
    section: Introduction
    quote: standard sequence models collapse to $<$34\%.
  saturation:
    value: 95
    section: Results, "Adaptation quality under extended episodes"
    quote: detection rates saturate ($>$95\% for all methods)
  budget_ms:
    value: 50
    section: Experimental Setup, "Metrics"; Table tab:inference
    quote: All methods fit within the 50\,ms control budget.
  ua_tom_median:
    value: 2
    section: Results, "Detection reliability across seeds"
    quote: \uatom{}'s median latency is 2 steps (P75 = 3), while GRU's median is 4 (P75 = 6).
    cell: {table: full, row: UA-ToM, column: Median}
  ua_tom_p75:
    value: 3
    section: Results, "Detection reliability across seeds"
    quote: \uatom{}'s median latency is 2 steps (P75 = 3), while GRU's median is 4 (P75 = 6).
    cell: {table: full, row: UA-ToM, column: P75}
  gru_median:
    value: 4
    section: Results, "Detection reliability across seeds"
    quote: \uatom{}'s median latency is 2 steps (P75 = 3), while GRU's median is 4 (P75 = 6).
    cell: {table: full, row: GRU, column: Median}
  gru_p75:
    value: 6
    section: Results, "Detection reliability across seeds"
    quote: \uatom{}'s median latency is 2 steps (P75 = 3), while GRU's median is 4 (P75 = 6).
    cell: {table: full, row: GRU, column: P75}
  delta:
    value: 0.78
    section: Results, "Internal dynamics"
    quote: remains nearly constant at approximately 0.78 throughout the episode
    cell: {table: dynamics, row: UA-ToM, column: Δ_t}
  update_baseline:
    value: 9.4e-5
    section: Results, "Internal dynamics"
    quote: (from $9.4 \times 10^{-5}$ to $5.4 \times 10^{-3}$)
    cell: {table: dynamics, row: UA-ToM, column: Update baseline}
  update_peak:
    value: 5.4e-3
    section: Results, "Internal dynamics"
    quote: (from $9.4 \times 10^{-5}$ to $5.4 \times 10^{-3}$)
    cell: {table: dynamics, row: UA-ToM, column: Update peak}
  # The paper's 17x does not follow from its own two figures (5.4e-3 / 9.4e-5 = 57); both are
  # shown, and the spike claim compares our peak / baseline with the stated 17x.
  update_spike:
    value: 17
    section: Results, "Internal dynamics"
    quote: increasing roughly $17\times$ relative to baseline
    cell: {table: dynamics, row: UA-ToM, column: Spike ×}
  update_decay:
    value: 10
    section: Results, "Internal dynamics"
    quote: decaying over approximately ten timesteps
    cell: {table: dynamics, row: UA-ToM, column: Decay}
  overshoot:
    value: 1.58
    section: Results, "Internal dynamics"
    quote: temporarily overshoots the oracle signal (1.58 compared with 1.0)
    cell: {table: dynamics, row: UA-ToM, column: Overshoot}
  oracle_step:
    value: 1.0
    section: Results, "Internal dynamics"
    quote: temporarily overshoots the oracle signal (1.58 compared with 1.0)
    cell: {table: dynamics, row: Oracle, column: Overshoot}
  prediction_error:
    value: 2.3
    section: Results, "Internal dynamics"
    quote: Action prediction error increases $2.3\times$ at $t_s + 1$
    cell: {table: dynamics, row: UA-ToM, column: Pred. error ×}

# The table of the text figures above that have no table of their own in the paper.
figure_tables:
  dynamics:
    label: fig:dynamics
    section: Results, "Internal dynamics"
    title: Internal dynamics around the switch (24 episodes, ManiSkill)
    columns: [Δ_t, Update baseline, Update peak, Spike ×, Decay, Overshoot, Pred. error ×]
    ours: {table: dynamics, matrix: paper-main, key: Method}

# Our figures (the plot a paper matrix lists under `figures:`): `beside` the report section they
# are drawn in (a table above, or one of ours: `transitions`, per-transition detection, and
# `operating`, threshold-free detection), and per paper matrix the paper's figure of the same
# content (label and the first sentence of its caption). A listed plot not here is drawn at the
# end of the report, under "Other figures".
plots:
  teaser:
    beside: benefit
    paper: {paper-main: {label: fig:teaser, title: Shared-workspace regime-switch detection}}
  heatmap:
    beside: transitions
    paper: {paper-main: {label: fig:heatmap, title: Detection reliability heatmap at ±3 step tolerance}}
  dynamics:
    beside: dynamics
    paper: {paper-main: {label: fig:dynamics, title: Internal dynamics around the regime switch}}
  crt:
    beside: adaptation
    paper: {paper-extended: {label: fig:crt, title: Close-range time (CRT) under extended episodes}}
  adaptation:
    beside: adaptation
    paper: {paper-extended: {label: fig:adaptation, title: Post-switch adaptation dynamics}}
  operating:
    beside: operating
