site_name: ecogear
site_description: A learned eco gearshift and eco-drive MPC, compiled to allocation-free C for vehicle ECUs
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, navigation.top, content.code.copy, search.highlight]
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [python]
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: google
validation:
  links:
    anchors: warn
    unrecognized_links: warn
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
nav:
  - Home: index.md
  - User guide:
      - Set-up: setup.md
      - Command line and configuration: usage.md
      - Vehicles: vehicles.md
      - Routes and baselines: routes.md
      - Previews: previews.md
      - Training the network: training.md
      - The generated C: generated-c.md
      - FMU, MISRA, A2L and AUTOSAR: formats.md
      - Eco-drive (speed and gear together): ecodrive.md
      - Benchmarks: benchmarks.md
      - Sweeps on Ray: sweeps.md
      - Safety manual: safety.md
  - Results:
      - Gear-only problem: results.md
      - Eco-drive problem: ecodrive-results.md
  - Design: design.md
  - Repository layout: layout.md
  - API reference: api.md
  - Changelog: changelog.md
