"""Geometry helpers that depend on numpy only (no simulator)."""
