"""Logging, checkpoints and run metadata."""
