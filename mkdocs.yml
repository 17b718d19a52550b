site_name: pineye
site_description: Strabismus surgery planning from a static, differentiable eye model
repo_url: https://github.com/pineye/pineye
edit_uri: ""
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest

# docs/hooks.py writes the command-line reference from pineye's argparse parsers and the API
# reference from pineye.__all__ at build time, and fills the two "generated" nav entries.
hooks:
  - docs/hooks.py

exclude_docs: |
  build_results.py
  hooks.py
  results/output/
  notebooks/figures/*.csv

plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include: ["notebooks/*.ipynb"]
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            # pineye's docstrings are prose (the math with units), not Google/NumPy fields:
            # shown as written, not parsed, so no docstring layout can break the build.
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            merge_init_into_class: true

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Plan a deviation: guides/plan.md
      - Plan from a nine-position measurement: guides/measured.md
      - Dose under uncertainty: guides/uncertainty.md
      - Two-muscle plans: guides/procedures.md
      - A myopic eye: guides/myopic-eye.md
      - The clinic page (pineye serve): guides/serve.md
      - OpenSim export and import: guides/opensim.md
      - Cohorts, sensitivity and activation studies: guides/studies.md
      - Calibration: guides/calibration.md
  - The model:
      - model.md
      - Parameters and sources: model-parameters.md
  - Validation and limitations: validation.md
  - Results:
      - results/index.md
      - Plan output: results/plan.md
      - Clinical validation: results/validation.md
      - Myopia: results/myopia.md
      - Myopic-eye assumptions: results/assumptions.md
      - Sensitivity: results/sensitivity.md
      - Decisions under uncertainty: results/uncertainty.md
      - Measured fields of gaze: results/measured.md
      - Two-muscle plans: results/procedures.md
      - Nine gazes and Hess charts: results/clinical.md
      - Field of gaze after surgery: results/comitance.md
      - Plant checks: results/plantchecks.md
      - Activations over the field: results/activations.md
      - Calibration: results/calibration.md
      - OpenSim: results/opensim.md
      - Performance: results/performance.md
  - Notebooks:
      - A tour of the model: notebooks/01_model_tour.ipynb
      - Planning one patient: notebooks/02_plan_one_patient.ipynb
      - Myopia and sensitivity: notebooks/03_myopia_and_sensitivity.ipynb
  - Command line: GENERATED-CLI
  - Python API: GENERATED-API
  - Changelog: changelog.md
