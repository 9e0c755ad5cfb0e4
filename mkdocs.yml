site_name: servocon
site_description: Inverse dynamics of underactuated mechanical systems with servo-constraints
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            heading_level: 3
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: true

nav:
  - Guide: index.md
  - First steps:
      - Getting started: getting-started.md
      - Built-in models: models.md
      - The command line: command-line.md
      - Result files: files.md
  - Your own problems:
      - Models in Python: own-models.md
      - Model files: model-files.md
      - Robots from URDF files: urdf.md
      - Fully actuated and overactuated systems: actuation.md
      - Closed loops and coupled joints: loops.md
      - Prescribed motions: trajectories.md
  - How it works:
      - The analysis: analysis.md
      - The solution: solving.md
      - Verification: verification.md
      - Stable inversion: stable-inversion.md
      - Speed: performance.md
  - Studies:
      - Closing the loop: tracking.md
      - Design studies (sweeps): sweeps.md
      - Actuator limits, the fastest maneuver: limits.md
      - The paper reproduced: reproduce.md
  - Reference:
      - API: api.md
      - Gallery: gallery.md
      - Troubleshooting: troubleshooting.md
      - Failure modes: failure-modes.md
      - Notes on the paper: paper-notes.md
      - Architecture: architecture.md
      - How to cite: cite.md
