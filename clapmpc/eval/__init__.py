"""Evaluation: rollouts, metrics, reports, benchmarks and the demo."""
