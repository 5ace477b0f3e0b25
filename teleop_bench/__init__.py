"""``teleop-bench``: the paper's experiments as a table and plots (BENCH.md)."""
