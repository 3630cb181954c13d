# The documentation site: `mkdocs build --strict` (docs/index.md, "Building this site").
# MkDocs (its built-in readthedocs theme) renders the Markdown of docs/ as it is,
# mkdocstrings the package's docstrings, mkdocs-jupyter executes the gallery's notebooks
# during the build (JAXSYNC_DOCS_EXECUTE=false renders them unexecuted: tests/test_docs.py,
# beside tests/test_gallery.py, which executes each). Strict: every warning fails the
# build, and every link, anchor and cross-reference is validated (below).
site_name: jaxsync
site_description: >-
  Scale-free output synchronization of heterogeneous linear agents with unknown,
  non-uniform input delays: exact design in NumPy/SciPy/SLICOT, simulation in JAX.
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false
exclude_docs: |
  hooks/

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

theme:
  name: readthedocs
  navigation_depth: 3
  collapse_navigation: true

hooks:
  - docs/hooks/site.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight

plugins:
  - search
  - mkdocs-jupyter:
      include: ["gallery/*.ipynb"]
      execute: !ENV [JAXSYNC_DOCS_EXECUTE, true]
      allow_errors: false
      include_source: true
      cache: false
      kernel_name: python3
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 2
            extensions:
              - docs/hooks/griffe_roles.py:SphinxRoles

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - How-to guides:
      - how-to/index.md
      - Your own agents: how-to/own-agents.md
      - A study: how-to/study.md
      - Tuning eps and rho: how-to/tuning.md
      - Time-varying delays and switching graphs: how-to/time-varying.md
      - A large network: how-to/large-network.md
      - A cluster (Dask, job arrays): how-to/cluster.md
      - Reading results (pandas, xarray): how-to/results.md
  - Gallery:
      - gallery/index.md
      - Case 2 step by step: gallery/case2_step_by_step.ipynb
      - Your own agent class: gallery/own_agent_class.ipynb
      - A scale-free study: gallery/scale_free_study.ipynb
      - Tuning eps and rho: gallery/tuning_region.ipynb
      - Delays that move: gallery/moving_delays.ipynb
      - 100,000 agents: gallery/large_network.ipynb
  - Explanation:
      - explanation/index.md
      - The mathematics: math.md
      - Performance notes: performance-notes.md
  - Reference:
      - reference/index.md
      - Files and commands: formats.md
      - Command line: reference/commands.md
      - Python API:
          - reference/api/index.md
          - Scenarios and systems: reference/api/models.md
          - Design: reference/api/design.md
          - Simulation: reference/api/sim.md
          - Graphs: reference/api/graphs.md
          - Studies: reference/api/study.md
          - Results and exports: reference/api/io.md
          - Tuning: reference/api/tune.md
          - Errors, caches, progress: reference/api/support.md
      - Where things live: where-things-live.md
      - Testing: testing.md
  - Results:
      - Benchmarks: repo/BENCHMARKS.md
      - Studies on the paper's agents: repo/studies/README.md
      - Tuning on the paper's agents: repo/studies/tune/README.md
  - How to cite: citing.md
