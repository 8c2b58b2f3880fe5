site_name: ta40-calib
site_description: Model-driven kinematic calibration of serial robot arms on Pinocchio
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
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
            heading_level: 2
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
nav:
  - Home: index.md
  - Command line: cli.md
  - From Python: python.md
  - Python API: api.md
  - Data formats: data-formats.md
  - report.json: report-json.md
  - Instruments: instruments.md
  - Beyond geometry: models.md
  - Method: method.md
  - From the robot and back: history-and-export.md
  - Architecture: architecture.md
  - Modules: modules.md
  - Benchmarks: benchmarks.md
  - Limitations: limitations.md
  - Notebooks: notebooks.md
  - Tests: testing.md
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
