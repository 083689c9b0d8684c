"""Synthetic scene generators, the labelled object data-set format, and loaders for public data-set layouts."""
