site_name: daetissue
site_description: Tissue rheology as one index-1 DAE
docs_dir: docs
site_dir: build/site
nav:
  - Home: index.md
  - Command line: cli.md
  - Pictures: pictures.md
  - Datasets and VTK: datasets.md
  - Tutorial: tutorial.md
  - Scenes: scenes.md
  - Model: model.md
  - Laws: laws.md
  - Integrators: integrators.md
  - Rheometry: rheometry.md
  - Tissues: tissues.md
  - Remodelling: remodelling.md
  - Fitting: fitting.md
  - Performance: performance.md
  - Reproduction: reproduction.md
  - Architecture: architecture.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
markdown_extensions:
  - tables
  - fenced_code
  - toc:
      permalink: true
validation:
  links:
    not_found: warn
    anchors: warn
