"""Evaluation: metrics, LiDAR baseline, real-geometry benchmarks, ablations, figures, reports."""
