"""Sweeps: a grid of ``espo train`` runs scheduled by Ray Tune (docs/sweeps.md)."""
