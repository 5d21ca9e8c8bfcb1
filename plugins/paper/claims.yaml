# The paper's claims and what "holds" means for each: the one place the report's verdicts come
# from (rules: plugins/paper/claims.py; docs/report.md explains each).
#
# A claim names the table its numbers come from (an id of paper.yaml's `tables` or
# `figure_tables`; ours is the `ours` table set beside it), optionally the detection tolerance to
# build it at (default: the paper table's), `variant` (a row filter, e.g. the inference table's
# mode), `min_seeds` (fewer stored seeds: not comparable) and `incomparable` (a reason the
# paper's setting cannot be met here: the numbers are shown, the verdict is "not comparable").
# Its `checks` must all hold. A cell is {row, column} with the paper's row names, compared with
# the paper's value of the same cell (a table entry or a figure placed there); a bound or an
# expected value is a number (our tolerance) or {figure: ID} (a figure of paper.yaml).
# Tolerances are ours, in the units of the column (percentage points for rates).
# `quote` is the paper's wording (checked against the .tex).

claims:
  - id: detection-halves-collisions
    claim: Detection cuts post-switch collisions by about half (2.34 → 1.11, 52%).
    section: Results, "Detection reduces collisions"
    quote: Enabling detection reduces post-switch collisions from $2.34 \pm 0.40$ to $1.11 \pm 0.12$ per episode, corresponding to a 52\% reduction.
    table: benefit
    checks:
      - rule: reduction
        before: {row: No detection, column: Post-Switch Collisions}
        after: {row: Detection (mean across methods), column: Post-Switch Collisions}
        expected: {figure: reduction}
        tolerance: 15

  - id: all-methods-100-at-5
    claim: At ±5 every method reaches 100% hard detection.
    section: Results, "Detection reliability across seeds"
    quote: At the standard $\pm 5$ tolerance, all methods achieve 100\% and appear equivalent.
    table: perseed
    tolerance: 5
    checks:
      - rule: bounds
        rows: all
        columns: [Mean]
        min: {figure: pm5_all}
        tolerance: 2

  - id: three-tiers-at-3
    claim: At ±3 the methods separate into three tiers (>82%, 58–62%, <34%).
    section: Results, "Detection reliability across seeds"; Introduction
    quote: At $\pm 3$, methods separate into three tiers.
    table: perseed
    checks:
      - rule: tiers
        column: Mean
        tolerance: 5
        tiers:
          - {rows: [Ctx-Cond., UA-ToM, Mamba, Transformer], min: {figure: fast_tier}}
          - {rows: [LIAM, BOCPD], min: {figure: agent_tier_low}, max: {figure: agent_tier_high}}
          - {rows: [GRU, BToM], max: {figure: slow_tier}}

  - id: fast-tier-every-seed
    claim: The fast detectors (UA-ToM, Mamba, Transformer) stay above 82% on every seed.
    section: Results, "Detection reliability across seeds"
    quote: Transformer) maintain $>$82\% across all seeds.
    table: perseed
    checks:
      - rule: bounds
        rows: [UA-ToM, Mamba, Transformer]
        columns: [S0, S1, S2, S3, S4]
        min: {figure: fast_tier}
        tolerance: 0

  - id: ua-tom-highest-detection
    claim: UA-ToM has the highest hard detection at ±3 among unassisted methods (85.7%).
    section: Results, "Detection reliability across seeds"
    quote: Among unassisted methods, \uatom{} achieves the highest mean detection (85.7\%)
    table: perseed
    checks:
      - rule: extreme
        direction: highest
        row: UA-ToM
        among: [Mamba, Transformer, LIAM, BOCPD, GRU, BToM]
        columns: [Mean]
        tolerance: 0

  - id: ua-tom-highest-reliability
    claim: UA-ToM has the highest reliability ratio among unassisted methods (R = 0.93).
    section: Results, "Detection reliability across seeds"
    quote: and reliability ratio ($R = 0.93$).
    table: perseed
    min_seeds: 2
    checks:
      - rule: extreme
        direction: highest
        row: UA-ToM
        among: [Mamba, Transformer, LIAM, BOCPD, GRU, BToM]
        columns: [R]
        tolerance: 0

  - id: ctx-cond-slightly-above
    claim: Context-Conditioned (privileged) is slightly above UA-ToM at ±3 (86.1% vs 85.7%).
    section: Results, "Detection reliability across seeds"
    quote: The Context-Conditioned baseline (86.1\%) slightly exceeds \uatom{}
    table: perseed
    checks:
      - rule: difference
        a: {row: Ctx-Cond., column: Mean}
        b: {row: UA-ToM, column: Mean}
        min: 0
        max: 5

  - id: latency-quantiles
    claim: UA-ToM's median latency is 2 steps (P75 3), GRU's 4 (P75 6).
    section: Results, "Detection reliability across seeds"
    quote: \uatom{}'s median latency is 2 steps (P75 = 3), while GRU's median is 4 (P75 = 6).
    table: full
    checks:
      - rule: near
        cells:
          - {row: UA-ToM, column: Median}
          - {row: UA-ToM, column: P75}
          - {row: GRU, column: Median}
          - {row: GRU, column: P75}
        tolerance: 1

  - id: ua-tom-fastest-practical
    claim: UA-ToM has the lowest mean latency among practical (unassisted) detectors (9.9 steps).
    section: Results, "Latency"
    quote: \uatom{} detects regime changes in 9.9 steps on average (Table~\ref{tab:full}), the fastest among practical detectors.
    table: full
    checks:
      - rule: extreme
        direction: lowest
        row: UA-ToM
        among: [Transformer, Mamba, LIAM, BOCPD, GRU, BToM]
        columns: [Latency]
        tolerance: 0

  - id: extended-detection-saturates
    claim: With 300-step episodes detection saturates above 95% for every detecting method.
    section: Results, "Adaptation quality under extended episodes"
    quote: detection rates saturate ($>$95\% for all methods)
    table: adaptation
    checks:
      - rule: bounds
        # not the paper's zero-shot "UA-ToM" row (trained on Overcooked): we do not run it
        # (docs/fidelity.md, "Cross-domain heads"), so a claim that names it would be
        # not comparable here whatever the other rows say
        rows: [Oracle, Ctx-Cond., UA-ToM (MS), Mamba, LIAM]
        columns: [Det%]
        min: {figure: saturation}
        tolerance: 0

  - id: ua-tom-crt-below-oracle
    claim: In the extended protocol UA-ToM (MS) has a lower close-range time than the Oracle (4.8 vs 5.3).
    section: Results, "Adaptation quality under extended episodes"; Abstract
    quote: \uatom{} (MS) achieves the lowest CRT (4.8), including lower than Oracle (5.3)
    table: adaptation
    checks:
      - rule: difference
        a: {row: UA-ToM (MS), column: CRT}
        b: {row: Oracle, column: CRT}
        max: 0
        strict: true

  - id: ua-tom-lowest-crt
    claim: In the extended protocol UA-ToM (MS) has the lowest close-range time of all methods.
    section: Results, "Adaptation quality under extended episodes"
    quote: First, \uatom{} (ManiSkill variant) achieves the lowest CRT at 4.8 steps
    table: adaptation
    checks:
      - rule: extreme
        direction: lowest
        row: UA-ToM (MS)
        among: [Oracle, Ctx-Cond., Mamba, LIAM, No Detection]  # no zero-shot row (above)
        columns: [CRT]
        tolerance: 0

  - id: overcooked-ua-tom-highest-floor
    claim: In Overcooked UA-ToM has the highest detection floor in every layout and variant.
    section: Results, "Cross-domain reliability (Overcooked)"
    quote: \uatom{} consistently achieves the highest detection floor and the lowest coefficient of variation across all settings.
    table: overcooked
    min_seeds: 2
    checks:
      - rule: extreme
        direction: highest
        row: UA-ToM
        among: [Transformer, GRU]
        columns: [Cramped-1 Fl., Asym.-1 Fl., Cramped-2 Fl., Asym.-2 Fl.]
        tolerance: 0

  - id: overcooked-ua-tom-lowest-cv
    claim: In Overcooked UA-ToM has the lowest coefficient of variation in every layout and variant.
    section: Results, "Cross-domain reliability (Overcooked)"
    quote: \uatom{} consistently achieves the highest detection floor and the lowest coefficient of variation across all settings.
    table: overcooked
    min_seeds: 2
    checks:
      - rule: extreme
        direction: lowest
        row: UA-ToM
        among: [Transformer, GRU]
        columns: [Cramped-1 CV, Asym.-1 CV, Cramped-2 CV, Asym.-2 CV]
        tolerance: 0

  - id: bocpd-most-separable
    claim: BOCPD's embeddings have the largest mean Bhattacharyya distance (322.2).
    section: Results, "Representation separability"
    quote: BOCPD achieves the largest mean Bhattacharyya distance (322.2)
    table: separability
    checks:
      - rule: extreme
        direction: highest
        row: BOCPD
        among: [GRU, LIAM, Ctx-Cond., Mamba, UA-ToM, Transformer, BToM]
        columns: [Mean Dist.]
        tolerance: 0

  - id: ablation-prediction-error-maniskill
    claim: On ManiSkill removing the prediction error costs the most switch F1 (0.558 → 0.121).
    section: Results, "Cross-domain ablation"
    quote: In continuous manipulation (ManiSkill), hierarchical prediction error is critical
    table: ablation
    checks:
      - rule: largest_change
        reference: Full UA-ToM
        rows: ["- Hier. Pred. Error", "- Causal Attention", "- Selective SSM",
               "- Contrastive Memory", "- Integration Layer"]
        column: ManiSkill F1
        direction: decrease
        expected: "- Hier. Pred. Error"

  - id: ablation-attention-overcooked
    claim: On Overcooked removing causal attention costs the most latency (13.3 → 26.4 steps).
    section: Results, "Cross-domain ablation"
    quote: In discrete coordination (Overcooked), causal attention dominates
    table: ablation
    checks:
      - rule: largest_change
        reference: Full UA-ToM
        rows: ["- Hier. Pred. Error", "- Causal Attention", "- Contrastive Memory",
               "- Integration Layer"]
        column: Overcooked Lat.
        direction: increase
        expected: "- Causal Attention"

  - id: delta-near-constant
    claim: UA-ToM's SSM step Δ_t stays near-constant at about 0.78 across the switch.
    section: Results, "Internal dynamics"; UA-ToM Architecture
    quote: remains nearly constant at approximately 0.78 throughout the episode
    table: dynamics
    checks:
      - rule: near
        cells: [{row: UA-ToM, column: Δ_t}]
        tolerance: 0.1
      - rule: bounds
        rows: [UA-ToM]
        columns: [Δ_t range]
        max: 0.1
        tolerance: 0

  - id: update-spike-at-switch
    claim: UA-ToM's state update ‖b_t − b_{t−1}‖ spikes about 17× at the switch.
    section: Results, "Internal dynamics"
    quote: increasing roughly $17\times$ relative to baseline
    table: dynamics
    checks:
      - rule: within_factor
        cell: {row: UA-ToM, column: Spike ×}
        factor: 2
      - rule: bounds
        rows: [UA-ToM]
        columns: [Peak τ]
        max: 3
        tolerance: 0

  - id: belief-overshoot
    claim: UA-ToM's belief change overshoots the Oracle's step (1.58 vs 1.0).
    section: Results, "Internal dynamics"
    quote: temporarily overshoots the oracle signal (1.58 compared with 1.0)
    table: dynamics
    checks:
      - rule: near
        cells: [{row: UA-ToM, column: Overshoot}]
        tolerance: 0.3

  - id: prediction-error-jump
    claim: UA-ToM's action prediction error rises about 2.3× at t_s + 1.
    section: Results, "Internal dynamics"
    quote: Action prediction error increases $2.3\times$ at $t_s + 1$
    table: dynamics
    checks:
      - rule: within_factor
        cell: {row: UA-ToM, column: Pred. error ×}
        factor: 1.5

  - id: inference-within-budget
    claim: Every method fits the 50 ms control budget with the paper's T = 50 window.
    section: Results, "Inference overhead"
    quote: All methods fit within the 50\,ms control budget.
    table: inference
    variant: {Mode: window}
    checks:
      - rule: bounds
        rows: all
        columns: [P99 (ms)]
        max: {figure: budget_ms}
        tolerance: 0

  - id: ua-tom-overhead
    claim: UA-ToM adds 7.41 ms per step, 14.8% of the 50 ms budget.
    section: Results, "Inference overhead"; Abstract
    quote: \uatom{} requires 7.41\,ms per forward pass (14.8\% of a 50\,ms budget).
    table: inference
    variant: {Mode: window}
    incomparable: the paper times an RTX 6000 Ada GPU; `regime bench latency` times one CPU thread
    checks:
      - rule: near
        cells:
          - {row: UA-ToM, column: Mean (ms)}
          - {row: UA-ToM, column: Budget}
        tolerance: 1
