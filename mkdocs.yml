# Documentation site: mkdocs-material + mkdocstrings[python] (the stack diffrax and equinox
# use). Build with `mkdocs build --strict`; serve locally with `mkdocs serve`.
site_name: jaxshape
site_description: Differentiable simulation and gradient-based design of container cranes and electrostatic torsional micromirrors, in JAX.
repo_name: jaxshape
strict: true  # a warning (broken reference, undocumented public name) fails the build

theme:
  name: material
  features:
    - navigation.sections
    - toc.integrate
    - header.autohide
    - content.code.copy
  palette:
    - scheme: default
      primary: white
      accent: amber
      toggle:
        icon: material/weather-night
        name: Switch to dark mode
    - scheme: slate
      primary: black
      accent: amber
      toggle:
        icon: material/weather-sunny
        name: Switch to light mode
  icon:
    logo: material/crane

# hooks.py expands the `<!-- api ... -->` markers of the API pages from the packages'
# __init__.py re-exports (so a new public name appears without editing the pages) and
# fails the strict build on a public name without a docstring.
hooks:
  - docs/_hooks.py
exclude_docs: |
  _*.py

extra_javascript:
  - _static/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

markdown_extensions:
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: "¤"
      toc_depth: 3

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            heading_level: 3
            members_order: source
            show_bases: false
            show_if_no_docstring: false  # eqx fields are described in the class docstring
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: false
            separate_signature: true
            show_source: false
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - The container crane: guides/crane.md
      - The micromirror: guides/mirror.md
      - Your own system: guides/your-own-system.md
      - The reproduction report: guides/report.md
      - Benchmarks: guides/benchmarks.md
  - Tutorials:
      - A MEMS designer's own mirror: examples/own_mirror.md
      - A crane engineer's own transfer: examples/own_transfer.md
      - Delayed feedback for a controls researcher: examples/delayed_feedback.md
  - API reference:
      - Overview: api/index.md
      - jaxshape.crane: api/crane.md
      - jaxshape.mirror: api/mirror.md
      - jaxshape.numerics: api/numerics.md
      - jaxshape.report: api/report.md
