"""Reliability checks: long randomized runs that count what must never happen (limit violations, NaNs, penetration)."""
