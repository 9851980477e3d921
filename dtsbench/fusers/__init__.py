"""Temporal fusers: per-scan probabilities in, beliefs fused over the sequence out."""
