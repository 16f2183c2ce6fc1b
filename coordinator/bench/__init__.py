"""The benchmarks behind ``dgaps bench engine|zenoh|cpu|hosts|codec``, and the JSON record each can write.

Each sub-command's work is one function here (``bench_engine``,
``bench_zenoh``, ``bench_cpu``, ``bench_hosts``, ``bench_codec``) that says
its table line by line and returns its figures; ``record`` writes those
figures with the command line, the commit and the machine. Benchmarks print
numbers and assert nothing: on a shared machine only ratios taken in one run
mean anything.
"""

STEPS = 50
"""T of every run over zenoh that a benchmark makes (one host or several)."""
