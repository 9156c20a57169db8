# dse's documentation site: `make docs` builds it (mkdocs build --strict -d build/site); `make test`
# runs it through tests/test_docs.py, with every console example of these pages run and compared.
site_name: dse — driving swarm evolution
docs_dir: docs
site_dir: build/site
strict: true
theme: mkdocs
use_directory_urls: false
# every link, image and anchor is checked; with strict, a warning fails the build
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
    anchors: warn
markdown_extensions:
  - toc:
      permalink: false
  - tables
  - fenced_code
nav:
  - Home: index.md
  - Installing and running: install.md
  - dse evolve: evolve.md
  - Evolving in arena_gate: arena-gate.md
  - Multi-objective, swarms, Ray: beyond.md
  - The other commands: commands.md
  - Running a study: study.md
  - Configuration and worlds: configuration.md
  - Your own worlds (SDF, ROS maps): own-worlds.md
  - The robot and its physics: robot.md
  - Behaviours and genomes: genomes.md
  - Fitness: fitness.md
  - ROS 2: ros2.md
  - How dse is fast: speed.md
  - Measurements: measurements.md
  - Development: development.md
