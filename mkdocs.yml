site_name: dgaps
site_description: Distributed GAPS reinforcement learning for self-reconfiguring modular robots
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Tutorial:
      - tutorial/index.md
      - Install: tutorial/install.md
      - A first run: tutorial/first-run.md
      - The same run over zenoh: tutorial/over-zenoh.md
      - A first experiment: tutorial/first-experiment.md
      - A run over two hosts: tutorial/two-hosts.md
  - How-to guides:
      - Experiments, sweeps and learned policies: how-to/experiments.md
      - Experiments on Dask: how-to/dask.md
      - Faults and resume: how-to/faults-and-resume.md
      - Bandwidth: how-to/bandwidth.md
      - Benchmarks: how-to/benchmarks.md
      - Several hosts: how-to/several-hosts.md
      - The PettingZoo environment: how-to/pettingzoo.md
      - TensorBoard: how-to/tensorboard.md
      - The Rerun viewer: how-to/watch.md
  - Reference:
      - Commands: reference/cli.md
      - The command line's conventions: reference/command-line.md
      - Scenario files: reference/scenario.md
      - Conditions: reference/conditions.md
      - The run directory: reference/run-directory.md
      - Messages: reference/messages.md
      - The wire protocol: reference/protocol.md
      - The source tree: reference/layout.md
  - Explanation:
      - The model: explanation/model.md
      - The agreement algorithms: explanation/agreement.md
      - Why the engine and the processes give the same run: explanation/same-run.md
      - The runtime's design: explanation/runtime.md
      - Fault semantics: explanation/faults.md
  - Results:
      - The thesis's claims: results/index.md
      - The experiments: results/experiments.md
      - Faults and loss: results/faults.md
      - Bandwidth: results/bandwidth.md
      - What a byte buys: results/frontier.md
      - Performance: results/performance.md
