"""Baseline agents of the paper, one file per algorithm."""
