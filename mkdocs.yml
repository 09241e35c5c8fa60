# The documentation site: `make docs` builds it into site/ with --strict (a warning fails the build, as in
# the tests); the env pages are rendered from the envs' docstrings by mkdocstrings. The generated blocks
# of the pages (<!-- benchmark:... -->, <!-- speed:... -->) are written by `make readme-tables` and
# `make readme-speed`, as the README's.
site_name: ibvs-gym
site_description: A Gymnasium benchmark for learned versus analytic visual servoing
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  # the README's sections that the site shows too (its install, commands, quickstart and results in brief),
  # included rather than copied: <!-- --8<-- [start:NAME] --> ... [end:NAME] in README.md
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            members_order: source
            heading_level: 2
nav:
  - Home: index.md
  - Getting started:
      - Installation and the two commands: install.md
      - Quickstart: quickstart.md
  - Environments:
      - Environments: envs.md
      - Scenario tiers: tiers.md
      - Env reference (docstrings): api/envs.md
  - Baselines: baselines.md
  - Training: training.md
  - Benchmark:
      - The benchmark: benchmark.md
      - Robustness curves: robustness.md
      - Where the assumptions break: assumptions.md
      - The MuJoCo arm envs: arm.md
      - Vision-impedance control: contact.md
      - The other visual features: features.md
      - Reference cases: analytic.md
  - Conventions: conventions.md
  - What is checked: checked.md
  - Speed: speed.md
  - Package layout: layout.md
  - Notebooks: notebooks.md
  - Licence, citation, references: references.md
