# The manual as a site: `pip install -e '.[docs]'`, then `mkdocs serve` (or `mkdocs build --strict`,
# as tests/test_docs_and_benchmarks.py does, so a broken link fails the tests).
site_name: armfm-harness
site_description: A benchmark harness for ARM-FM, Automated Reward Machines via Foundation Models
docs_dir: docs
theme:
  name: material
  features: [navigation.sections, content.code.copy]
markdown_extensions: [tables, admonition, toc]
validation:
  links:
    not_found: warn
    anchors: warn
nav:
  - Home: index.md
  - The main command: run.md
  - Task sets and environments: tasksets.md
  - FM serving and generation: serving.md
  - Training: training.md
  - Evaluation and leaderboards: evaluation.md
  - Sweeps: sweeps.md
  - Running on a cluster: cluster.md
  - The LARM format: larm-format.md
  - Labeling functions: labeling.md
  - Untrusted input: untrusted-input.md
  - CLI reference: cli.md
  - Benchmarks: benchmarks.md
  - Results:
      - Every kept record: results.md
      - Training results: results/training.md
      - A small XLand sweep on 2 cores: results/xland-small-sweep-2-cores.md
  - Libraries, and why: libraries.md
  - Layout: layout.md
  - Design: design.md
  - Facts: facts.md
