"""Sink stages: result rows of the decisions that reach them, to CSV, JSON lines, SQLite, UDP or stdout."""
