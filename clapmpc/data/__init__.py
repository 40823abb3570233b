"""Demonstration datasets: schema, writer, reader (HDF5)."""
