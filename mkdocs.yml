site_name: ukjax
site_description: A differentiable, batched JAX simulator of Udwadia-Kalaba adaptive robust control of an omnidirectional robot, with a PID baseline
docs_dir: docs
site_dir: site
theme:
  name: mkdocs
hooks:
  - docs_hooks.py  # commands/*.md: one page per command, generated from ukjax.cli's parsers
strict: true
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false  # the docstrings name types in prose, the signatures annotate
            show_source: false
            show_root_heading: true
            heading_level: 2
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Commands: commands/index.md  # expanded by docs_hooks.py into one page per command
  - Reproducing the paper: reproduction.md
  - Sweeps and heatmaps: sweeps.md
  - Tuning gains: tuning.md
  - Pareto fronts: front.md
  - Hardware limits: hardware.md
  - Systems, controllers, laws: systems.md
  - Results as data and the explorer: data.md
  - Job arrays (shards and merge): job-arrays.md
  - Several machines: distributed.md
  - The model and the paper: model.md
  - Theorem 1, measured: theorem.md
  - Architecture: architecture.md
  - Performance: performance.md
  - Guarantees and limits: guarantees.md
  - Reliability: reliability.md
  - Python API: api.md
