"""mypy over the product as it is installed: ``python tools/typecheck.py [mypy options]``.

The folders solvers/ and studies/ install as ``escortopt.solvers`` and ``escortopt.studies``
(pyproject.toml's package-dir), which mypy cannot see through setuptools' editable install.
So this builds the installed layout as a tree of links, ``build/typecheck/escortopt/``
(escortopt/'s entries, with ``solvers`` and ``studies`` beside them) and ``tools``, and runs
mypy there with the project's settings: every import between the three packages is then
checked, not taken as Any.  ``make lint`` runs it; it exits with mypy's status.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TREE = ROOT / "build" / "typecheck"


def link_tree() -> Path:
    """``build/typecheck`` made anew: the package ``escortopt`` as installed, and ``tools``."""
    if TREE.exists():
        shutil.rmtree(TREE)
    package = TREE / "escortopt"
    package.mkdir(parents=True)
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    for entry in (ROOT / "escortopt").iterdir():
        if entry.name != "__pycache__":
            (package / entry.name).symlink_to(entry)
    for name, folder in setup["package-dir"].items():
        if name.startswith("escortopt."):
            (package / name.split(".", 1)[1]).symlink_to(ROOT / folder, target_is_directory=True)
    (TREE / "tools").symlink_to(ROOT / "tools", target_is_directory=True)
    return TREE


def main(argv: list[str]) -> int:
    tree = link_tree()
    command = [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
               "--cache-dir", str(ROOT / ".mypy_cache"), *argv, "escortopt", "tools"]
    return subprocess.run(command, cwd=tree, env={**os.environ, "MYPYPATH": ""}).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
