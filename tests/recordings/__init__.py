"""Tests of the recordings package (format, writer, reader, nbv-rec)."""
