"""craneassist.benchmarks."""
