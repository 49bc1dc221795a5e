"""Shading: spherical harmonics (and, with the reflective branch, GGX / split-sum)."""
