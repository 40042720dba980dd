# The docs book: `make docs` builds it (mkdocs build --strict) into target/docs-site/; CI runs it, so a
# broken link, a missing anchor or a page left out of the nav fails. MkDocs and its dependencies are
# pinned in docs/requirements.txt.
site_name: DEFT planning service
site_description: Failure-aware joint-space trajectory planning for the Franka Panda, as a gRPC service
docs_dir: docs
site_dir: target/docs-site
use_directory_urls: false
strict: true
theme:
  name: readthedocs
  navigation_depth: 3
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
exclude_docs: |
  requirements.txt
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The command line: cli.md
  - The gRPC API: grpc-api.md
  - Poses and sequences: poses-and-sequences.md
  - Scenes: scenes.md
  - Validation: validation.md
  - Timing: timing.md
  - The 3D view: view.md
  - The Python client: python-client.md
  - Deployment and security: deployment.md
  - Evaluation: evaluation.md
  - Results: results.md
  - The scene benchmark: scene-benchmark.md
  - Benchmarks: benchmarks.md
  - The classical planners: planners.md
  - Training data: training-data.md
  - Formats:
      - Dataset format: dataset-format.md
      - Results format: results-format.md
  - Data:
      - Committed runs: results/README.md
      - "Report: quick-s1": results/quick-s1/report.md
      - "Report: scenes-s1": results/scenes-s1/report.md
      - "Report: near-contact-s7": results/near-contact-s7/near-report.md
      - Measurements: measurements/README.md
  - Specifications:
      - Overview: spec/index.md
      - DESIGN.md: spec/DESIGN.md
      - EVALUATION.md: spec/EVALUATION.md
      - PANDA.md: spec/PANDA.md
