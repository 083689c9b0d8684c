"""Stages that ship with evsort, written exactly as a third-party plugin would be.

Each is registered through the ``evsort.stages`` entry-point group in
``pyproject.toml`` and uses only the public protocol in
:mod:`evsort.inspection.stages`.
"""
