"""Side-by-side benchmarks against peers; results in docs/benchmarks.md."""
