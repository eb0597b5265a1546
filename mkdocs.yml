# The documentation site: MkDocs with the Material theme, the API reference from the docstrings
# (mkdocstrings). Build it with `mkdocs build --strict` (warnings are errors), or serve it live
# on 127.0.0.1:8000 with `mkdocs serve`.
site_name: mobman
site_description: Adaptive, coordinated, cooperative control of teams of mobile manipulators
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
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
  - mkdocstrings:
      default_handler: python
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
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
            show_if_no_docstring: false
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - The paper's layers in the code: architecture.md
      - Your own robots: own-robots.md
      - Robots: robots.md
      - Scenario reference: scenario.md
      - Command line and run folders: cli.md
      - MuJoCo: mujoco.md
      - Kinematic layer, pinv or QP: kinematic.md
      - Adaptation and the command envelope: adaptation.md
      - Safety in the loop: safety-in-the-loop.md
      - Safety by construction: safety.md
      - Reliability: reliability.md
      - The team over a network: deployment.md
      - Campaigns: campaigns.md
  - Results:
      - Experiments: experiments.md
      - Figures: figures.md
      - Performance: performance.md
      - Hostile inputs and faults: hostile-inputs.md
  - Examples: examples.md
  - API reference:
      - Top level: api/index.md
      - Control layers: api/control.md
      - Robot models: api/robots.md
      - Simulated world: api/world.md
      - Viewer and figures: api/viz.md
      - Experiments: api/experiments.md
      - Deployment: api/deployment.md
