site_name: jamrl
site_description: Strategically-timed sensor-jamming attacks against deep-RL agents
docs_dir: docs
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy

not_in_nav: |
  /results/detection/findings.md
  /results/detection/detectors.md

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Using jamrl:
      - Victims: victims.md
      - "Victims from other frameworks":
          - Overview: frameworks.md
          - "Stable-Baselines3 and rl-zoo3": frameworks/sb3.md
          - CleanRL: frameworks/cleanrl.md
          - Tianshou: frameworks/tianshou.md
          - "ONNX and Unity ML-Agents": frameworks/onnx.md
      - "Environments you already have": envs.md
      - "Third-party envs and wrappers from the CLI": envs-cli.md
      - "The oracle on any env": oracle-any-env.md
      - Scenarios: scenarios.md
      - The zoo: zoo.md
      - How the timings are read: timings.md
      - Timings at a target rate: rates.md
      - Sweeps and GRID.toml: sweeps.md
      - Hardening: hardening.md
      - PEPG adversaries: pepg.md
      - "Detection: can the victim tell?": detection.md
  - Results:
      - Results: results.md
      - Report (reproduce): results/report.md
      - Table 1: results/table1.md
      - "Table 1 across training seeds": results/seeds.md
      - Damage curves: results/curves.md
      - Oracle bound: results/oracle.md
      - Defence report: results/defense.md
      - "Timing table: Pong": results/pong.md
      - "Detection study": results/detection/detection.md
  - Engineering:
      - Reliability: reliability.md
      - Speed: speed.md
      - Contributing: contributing.md
      - Design notes: design.md
      - Reacher training notes: training/reacher.md
      - "The zoo, file by file": zoo-files.md
  - API: api.md
  - Changelog: changelog.md

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            heading_level: 3
            show_root_heading: false
            members_order: source
