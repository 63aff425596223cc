site_name: rxspike
site_description: >-
  Reactive, event-driven Gaussian message passing on factor graphs, with spiking (NEF/LIF)
  nonlinear factors
docs_dir: docs
strict: true
exclude_docs: |
  _hooks/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

hooks:
  - docs/_hooks/roles.py

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: false

nav:
  - Home: index.md
  - User guide:
      - tutorial.md
      - build-your-own-model.md
      - architecture.md
      - gaussian-messages.md
      - nonlinear-nodes.md
      - nef.md
      - event-simulator.md
      - spiking-node.md
      - learning.md
      - tracing.md
      - sweeps.md
      - neuromorphic.md
      - performance.md
      - api.md
  - API reference:
      - reference/index.md
      - reference/gaussian.md
      - reference/linalg.md
      - reference/errors.md
      - reference/rules.md
      - reference/engine.md
      - reference/models.md
      - reference/approx.md
      - reference/nef.md
      - reference/sim.md
      - reference/spiking.md
      - reference/agent.md
      - reference/learning.md
      - reference/tracing.md
      - reference/sweep.md
      - reference/neuromorphic.md
      - reference/mountain_car.md
      - reference/web.md
      - reference/cli.md
