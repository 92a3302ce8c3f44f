# The documentation site: `mkdocs build --strict` (scripts/test runs it; a warning fails).
# Navigation: docs/SUMMARY.md (mkdocs-literate-nav), in a newcomer's order; a page missing there
# fails the strict build. The API reference is generated from the docstrings at build time
# (docs/gen_api.py; docs/griffe_rst.py renders their reST roles and math), the CLI reference
# from the click commands (docs/gen_cli.py). scripts/check_site.py then checks the built HTML.
site_name: sdff-hil
site_description: Fixed-structure sampled-data feedforward with ILC, and a MuJoCo HIL emulator of a flexible-beam machine
docs_dir: docs
site_dir: site
strict: true
theme:
  name: readthedocs
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - pymdownx.superfences   # fences inside list items too
  - admonition
  - attr_list
  - pymdownx.arithmatex:
      generic: true
  # generated fragments (docs/generated/, written by scripts through scripts/_docgen.py):
  #   --8<-- "generated/<name>.md"
  - pymdownx.snippets:
      base_path: [docs]
      check_paths: true
plugins:
  - search
  - gen-files:
      scripts:
        - docs/gen_api.py
        - docs/gen_cli.py
  - literate-nav:
      nav_file: SUMMARY.md
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_rst.py:RstToMarkdown
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            merge_init_into_class: true
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
extra_javascript:
  - js/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js
exclude_docs: |
  gen_api.py
  gen_cli.py
  griffe_rst.py
  SUMMARY.md
  generated/
  sweep.toml
