"""Evaluation of an exploration run against the simulator's ground truth (coverage, map error)."""
