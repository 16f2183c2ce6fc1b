"""One robot module: its GAPS learner, its exchange cores, its node (sans-IO) and its process over zenoh."""
