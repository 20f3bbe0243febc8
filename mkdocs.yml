site_name: stableds
site_description: Learn provably stable dynamical-system motion policies from demonstrations.
# Offline site: no web fonts, no CDN scripts or styles; pages link to each other as files, so
# the built site/ also reads from disk (file://) with no server.
use_directory_urls: false
docs_dir: docs
exclude_docs: |
  /hooks/
strict: true

theme:
  name: material
  font: false          # no Google Fonts: the system's fonts
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    scheme: default
    primary: indigo

extra:
  generator: false     # no "Made with Material" link to the web in the footer

hooks:
  - docs/hooks/gallery.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            separate_signature: true
            show_signature_annotations: false
            merge_init_into_class: false
            extensions:
              - docs/hooks/rst_docstrings.py:RstDocstrings

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

nav:
  - Home: index.md
  - User guide:
      - Install: guide/install.md
      - Data layouts: guide/data.md
      - Methods: guide/methods.md
      - The certificate: guide/certificate.md
      - Metrics: guide/metrics.md
      - Benchmark protocol: guide/bench.md
      - Robots: guide/robots.md
      - The studio: guide/studio.md
      - Command line: guide/cli.md
  - Gallery: gallery/index.md
  - API reference:
      - Overview: api/index.md
      - Demonstrations: api/demos.md
      - Models: api/models.md
      - Mixtures: api/mixture.md
      - Certificates: api/lyapunov.md
      - Rollouts: api/rollout.md
      - Metrics: api/metrics.md
      - Data and files: api/data.md
      - Robot simulation: api/sim.md
      - Figures: api/plotting.md
  - Changelog: changelog.md
