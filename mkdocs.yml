# The documentation site: `mkdocs build --strict` (README, "Documentation"). Pages are docs/*.md;
# docs/hooks.py adds the committed results (figures, reports), puts in the repository files
# a page includes (--8<-- lines) and writes the footer's version and commit.
site_name: tsoft_jax
site_description: The t-soft update of target networks (Kobayashi & Ilboudo, 2021) in JAX
docs_dir: docs
site_dir: site
exclude_docs: |
  hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Getting started: index.md
  - The t-soft rule: algorithm.md
  - Using it: usage.md
  - The library in depth: guide.md
  - API reference: api.md
  - Studies:
      - The paper's study, reproduced: reproduction.md
      - Replay agents (SAC, TD3, DQN): offpolicy.md
  - Running the experiments: experiments.md
  - Benchmarks: benchmarks.md
  - Development: development.md
  - Changelog: changelog.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
hooks:
  - docs/hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
