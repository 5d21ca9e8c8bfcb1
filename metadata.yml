# Datasette metadata for a regime results db: `datasette results.db -m metadata.yml`.
# Every table and column of the store (core/store.py migrations) is described here;
# tests/test_metadata.py fails when a migration adds one that is not. Detection rates are not
# stored: `regime table` recomputes them from `episodes.alarms` at any tolerance, so the
# canned queries below give the stored metrics and counts behind the paper's tables.
title: regime results
description: Regime-switch detection episodes, per-episode metrics and benchmarks.
databases:
  results:
    tables:
      _sqlite_migrations:
        description: Schema migrations applied (sqlite-utils Migrations, set "regime").
        hidden: true
        columns:
          id: Row id.
          migration_set: Migration set name ("regime").
          name: Migration function name (m001_initial, ...).
          applied_at: When it was applied (ISO 8601, UTC).
      runs:
        description: One `regime run` (or `reproduce`) invocation of one matrix.
        columns:
          id: Run id.
          matrix: Matrix name (a variant of the file's is NAME+set-HASH).
          matrix_path: The matrix file as given.
          matrix_json: The matrix as validated, with --set overrides applied (JSON).
          command: The command line.
          started_at: Start time (ISO 8601, UTC).
          ended_at: End time (ISO 8601, UTC); null while running.
          status: Run status (interrupted when its process died).
          git_commit: Commit of the checkout that ran it.
          git_dirty: 1 when tracked files had uncommitted changes.
          host: Host name.
          python: Python version.
          versions_json: Versions of regime, its plugins and key libraries (JSON).
          git_diff_hash: Hash of the uncommitted diff (dirty trees).
          pid: Process id, to mark runs whose process died as interrupted.
          overrides_json: The --set overrides as given (JSON list).
      cells:
        description: One (domain, detector, seed) cell, identified by the hash of everything that determines its results.
        columns:
          hash: Content hash of the cell spec (its identity).
          matrix: Matrix that first stored it (run_cells lists every run that expanded it).
          domain: Domain plugin name.
          domain_label: Domain label in the matrix (the table's condition).
          detector: Detector plugin name.
          detector_label: Detector label in the matrix (the table's method row).
          seed: Seed.
          episodes: Test episodes the cell asks for.
          spec: The resolved cell spec (JSON).
          threshold: Alarm threshold from calibration on validation episodes.
          warmup: Steps before the first alarm may fire.
          params: Trainable parameters of the fitted detector.
          privileged: 1 when the detector reads privileged information (Oracle, Ctx-Cond.).
          fit_info: Fit summary (losses, epochs, times; JSON).
          status: Cell status (failed when a stage failed; see the failures table).
          run_id: Last run that wrote the cell.
          updated_at: Last write (ISO 8601, UTC).
          config: Short configuration tag shown by `regime cells`.
          role: Table role (oracle, method, no-detection).
          adapts: 1 when the controller adapts on the detector's alarms.
      episodes:
        description: One closed-loop test episode of a cell.
        columns:
          cell_hash: The cell (cells.hash).
          idx: Episode index within the cell.
          run_id: Run that stored it.
          seed: Seed.
          transition: Partner-type transition (BEFORE->AFTER).
          before_type: Partner type before the switch.
          after_type: Partner type after the switch.
          switch_time: Control step t_s of the (first) switch.
          change_times: Steps of every switch (JSON list).
          schedule: The partner schedule (JSON).
          horizon: Episode length in control steps.
          warmup: Steps before the first alarm may fire.
          threshold: Alarm threshold used.
          alarms: Control steps at which the detector alarmed (JSON list).
          wall_s: Wall-clock time of the episode.
        units:
          wall_s: s
      episode_metrics:
        description: Per-episode metrics (post_switch_collisions, total_collisions, crt, ...), one row per name.
        columns:
          cell_hash: The cell (cells.hash).
          idx: Episode index (episodes.idx).
          name: Metric name (docs/metrics.md).
          value: Metric value, in the metric's units (counts or steps).
      traces:
        description: Per-step traces of the first episodes of each cell, one binary record per episode.
        columns:
          cell_hash: The cell (cells.hash).
          idx: Episode index (episodes.idx).
          steps: Steps recorded.
          layout: Field names, shapes and dtypes of the record (JSON).
          data: The packed per-step arrays (core/trace_codec.py).
      benchmarks:
        description: Benchmark results (`regime bench latency`, ...), one row per benchmarked item.
        columns:
          id: Row id.
          kind: Benchmark kind (latency, ...).
          name: What was measured (a detector label, ...).
          created_at: When (ISO 8601, UTC).
          host: Host name.
          params: Trainable parameters of the measured detector.
          mean_ms: Mean time per step.
          p99_ms: 99th percentile time per step.
          mode: window or stream.
          figures: Every figure the benchmark measured (JSON).
          matrix: Matrix whose detectors were measured (null for ad hoc).
          git_commit: Commit measured.
          git_dirty: 1 when tracked files had uncommitted changes.
          git_diff_hash: Hash of the uncommitted diff.
        units:
          mean_ms: ms
          p99_ms: ms
      run_cells:
        description: Which cells each run expanded (a cell shared by several matrices appears once per run).
        columns:
          run_id: The run (runs.id).
          cell_hash: The cell (cells.hash).
          episodes: Test episodes the run asked of the cell.
      failures:
        description: Failed cells, with the stage, episode and step where they failed.
        columns:
          id: Row id.
          run_id: The run (runs.id).
          cell_hash: The cell (cells.hash).
          stage: dataset, fit, calibration, episode or worker.
          episode: Episode index, where the failure was in one.
          step: Control step, where the failure was in one.
          cause: One-line cause.
          traceback: Full traceback.
          created_at: When (ISO 8601, UTC).
      openloop:
        description: Open-loop scoring episodes (every detector of a seed scores the same ones), for threshold-free curves.
        columns:
          cell_hash: The cell (cells.hash).
          idx: Episode index.
          seed: Seed.
          transition: Partner-type transition (BEFORE->AFTER).
          switch_time: Control step t_s of the (first) switch.
          change_times: Steps of every switch (JSON list).
          horizon: Episode length in control steps.
          scores: Per-step switch scores (float32 array).
    queries:
      benefit:
        title: Post-switch collisions per method (tab:benefit, tab:full)
        description: Mean over seeds of per-seed mean post-switch collisions per episode, for the cells a matrix's runs expanded (superseded ones included; `regime table --table benefit` shows the current definition with CIs).
        sql: |-
          with per_seed as (
            select c.domain_label as condition, c.detector_label as method, c.seed,
                   avg(m.value) as value
            from episode_metrics m
            join cells c on c.hash = m.cell_hash
            where m.name = 'post_switch_collisions'
              and c.hash in (select rc.cell_hash from run_cells rc
                             join runs r on r.id = rc.run_id where r.matrix = :matrix)
            group by c.domain_label, c.detector_label, c.seed)
          select condition, method, count(*) as seeds, round(avg(value), 3) as collisions
          from per_seed group by condition, method order by condition, collisions
      adaptation:
        title: Close-range time and collisions per method (tab:adaptation)
        description: Mean over seeds of per-seed means of each stored metric (crt, post_switch_collisions, total_collisions), for the cells a matrix's runs expanded.
        sql: |-
          with per_seed as (
            select c.domain_label as condition, c.detector_label as method, c.seed, m.name,
                   avg(m.value) as value
            from episode_metrics m
            join cells c on c.hash = m.cell_hash
            where c.hash in (select rc.cell_hash from run_cells rc
                             join runs r on r.id = rc.run_id where r.matrix = :matrix)
            group by c.domain_label, c.detector_label, c.seed, m.name)
          select condition, method, name, count(*) as seeds, round(avg(value), 3) as value
          from per_seed group by condition, method, name order by condition, name, value
      inference:
        title: Inference latency per detector (tab:inference)
        description: The latest `regime bench latency` figures per detector and mode.
        sql: |-
          select name, mode, params, round(mean_ms, 3) as mean_ms, round(p99_ms, 3) as p99_ms,
                 host, matrix, created_at
          from benchmarks b
          where kind = 'latency' and id = (select max(id) from benchmarks
                                            where kind = 'latency' and name = b.name
                                              and coalesce(mode, '') = coalesce(b.mode, ''))
          order by mode, mean_ms
      scale:
        title: Seeds and test episodes per method (the report's Scale section)
        description: For the cells a matrix's runs expanded, seeds and stored test episodes per method.
        sql: |-
          select c.domain_label as condition, c.detector_label as method,
                 count(distinct c.seed) as seeds, count(e.idx) as episodes,
                 max(e.horizon) as horizon
          from cells c left join episodes e on e.cell_hash = c.hash
          where c.hash in (select rc.cell_hash from run_cells rc
                           join runs r on r.id = rc.run_id where r.matrix = :matrix)
          group by c.domain_label, c.detector_label order by condition, method
      failures:
        title: Failed cells
        description: Where and why cells failed (retried by the next `regime run`).
        sql: |-
          select f.cell_hash, c.matrix, c.detector_label, c.seed, f.stage, f.episode, f.step,
                 f.cause, f.created_at
          from failures f left join cells c on c.hash = f.cell_hash order by f.id desc
