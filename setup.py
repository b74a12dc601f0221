"""Package discovery for the folder layout: ``codec/`` is ``vhma``, ``cli/`` is ``vhma.cli`` and
``bench/`` is ``vhma.bench``. Every folder with an ``__init__.py`` under them is a package, so a new
sub-package is never left out of the wheel. Everything else is in ``pyproject.toml``."""

from pathlib import Path

from setuptools import setup

ROOTS = {"vhma": "codec", "vhma.cli": "cli", "vhma.bench": "bench"}


def discover() -> list[str]:
    here = Path(__file__).resolve().parent
    packages = []
    for name, folder in ROOTS.items():
        root = here / folder
        for init in sorted(root.rglob("__init__.py")):
            rel = init.parent.relative_to(root).parts
            packages.append(".".join((name, *rel)))
    return packages


setup(packages=discover(), package_dir=ROOTS)
