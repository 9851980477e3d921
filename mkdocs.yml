site_name: dtsbench
site_description: A Gymnasium-style streaming benchmark for temporally consistent LiDAR semantic segmentation
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - scripts/mkdocs_hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      check_paths: true
  - pymdownx.arithmatex:
      generic: true
extra_javascript:
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  data/
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Data sets and formats: datasets.md
  - Your own robot (ROS bags, Rerun): robots.md
  - Segmenters: segmenters.md
  - Fusers: fusers.md
  - Writing plugins: plugins.md
  - Metrics: metrics.md
  - The Gymnasium stream: gymnasium.md
  - Figures: visualising.md
  - Simulator: simulator.md
  - Training: training.md
  - Scaling out: scaling.md
  - Performance: performance.md
  - Reference:
      - CLI reference: cli.md
      - API reference: api.md
