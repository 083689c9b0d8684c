"""Maps the repository's top-level folders onto the ``evsort`` namespace.

``inspection/`` installs as ``evsort.inspection``, ``plugins/`` as ``evsort.plugins``
and so on; sub-packages are found automatically. Everything else is in pyproject.toml.
"""

from setuptools import find_packages, setup

ROOTS = ("inspection", "plugins", "datasets", "app")

packages, package_dir = [], {}
for root in ROOTS:
    package_dir[f"evsort.{root}"] = root
    packages.append(f"evsort.{root}")
    packages += [f"evsort.{root}.{sub}" for sub in find_packages(root, exclude=["*._tests", "*._tests.*"])]

setup(packages=packages, package_dir=package_dir)
