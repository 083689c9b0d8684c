"""Sorter stages: from a classified object and its track state to an action, a time and a place."""
