"""Every docs/*.md file that a module or a doc names exists (a stale pointer is a defect)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_named_doc_exists():
    missing = []
    for path in [*ROOT.glob("escortopt/**/*.py"), *ROOT.glob("solvers/*.py"), *ROOT.glob("studies/*.py"),
                 *ROOT.glob("docs/*.md"), ROOT / "README.md"]:
        for name in re.findall(r"docs/([A-Za-z0-9_-]+\.md)", path.read_text(encoding="utf-8")):
            if not (ROOT / "docs" / name).exists():
                missing.append(f"{path.relative_to(ROOT)} names docs/{name}")
    assert not missing, missing
