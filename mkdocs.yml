site_name: soro_spt
site_description: A JAX simulator and controllers for soft continuum robot arms (Fast Whole-Body Strain Regulation in Continuum Robots)
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: true

hooks:
  - docs/_hooks.py

exclude_docs: |
  _hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn

nav:
  - Home: index.md
  - Reference:
      - The model: model.md
      - Control laws: controllers.md
      - Actuators (tendons, chambers): actuation.md
      - Which controller when: which_controller.md
      - Table 1: table1.md
      - Sampled-data stability: sampled_data.md
      - Robustness to model error: robustness.md
      - Performance: performance.md
      - Sweeps: sweeps.md
      - Gain tuning: tuning.md
      - Experiments (command line, JSON): results.md
      - Architecture: architecture.md
  - API:
      - api/index.md
      - Arm: api/arm.md
      - Dynamics, statics: api/dynamics.md
      - Partition: api/partition.md
      - Actuation: api/actuation.md
      - Controllers: api/control.md
      - Simulation: api/simulate.md
      - Measures: api/measures.md
      - Analysis: api/analysis.md
      - Gain tuning: api/tune.md
      - Sweeps: api/sweep.md
      - Reference oracles: api/oracles.md
      - Plotting: api/plotting.md
      - SE(3), quadrature: api/lie.md
  - Notebook:
      - notebook/index.md
      - notebook/2026-12-13-hold-and-table1.md
      - notebook/2026-12-15-experiment-2.md
      - notebook/2026-12-15-fair-table.md
      - notebook/2026-12-15-matrix-form.md
      - notebook/2026-12-15-stiff-solver.md
      - notebook/2026-12-20-gradient-cost.md
      - notebook/2026-12-20-scheduled-path.md
      - notebook/2026-12-20-sweep-throughput.md
      - notebook/2026-12-20-test-suite.md
      - notebook/2026-12-21-stiff-gradient.md
      - notebook/2026-12-21-suite-memory.md
      - notebook/2026-12-25-noise-delay-box.md
      - notebook/2026-12-25-reverse-first-stage.md
      - notebook/2026-12-25-experiment-2-estimator.md
      - notebook/2026-12-21-tendon-arm.md
