"""cinelens benchmarks (``make bench``). Each ``bench/bench_<topic>.py`` defines ``run(report)``."""
