"""Tests of the reliability campaigns."""
