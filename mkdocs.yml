# The documentation site: `mkdocs build --strict` (scripts/test runs it; a warning fails).
# Navigation is automatic (folders are sections, files in name order, index.md first), so a
# new page under docs/ needs no edit here. The API reference is generated from the
# docstrings at build time (docs/gen_api.py), the CLI reference from the click commands.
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
  - fenced_code
  - admonition
  - attr_list
  - mkdocs-click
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
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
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
exclude_docs: |
  gen_api.py
  generated/
  sweep.toml
