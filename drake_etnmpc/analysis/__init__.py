"""What comes after a run: summary metrics, figures, replay, compare, sweeps, benchmarks."""
