"""The docs site builds strictly (mkdocs-material, mkdocstrings): every page, every
API page generated from the docstrings, every link inside the site.

Skipped when the docs extra (``pip install -e '.[docs]'``) is not installed.
"""

import os
import pathlib
import re
import subprocess
import sys

import pytest

pytest.importorskip("mkdocs")
pytest.importorskip("mkdocstrings")

ROOT = pathlib.Path(__file__).resolve().parents[1]
HISTORY = re.compile(r"earlier version|before this change|at stop [0-9]|was measured at [0-9a-f]{7}",
                     re.IGNORECASE)


def test_site_builds_strictly(tmp_path):
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet",
                        "--site-dir", str(tmp_path / "site")],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "site" / "api" / "simulate" / "index.html").exists()


def test_every_page_is_in_the_site_navigation():
    """A page left out of mkdocs.yml's nav is built but unreachable (mkdocs only logs it)."""
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in sorted((ROOT / "docs").rglob("*.md")):
        rel = page.relative_to(ROOT / "docs").as_posix()
        assert rel in nav, f"docs/{rel} is not in mkdocs.yml's nav"


def test_reference_pages_hold_no_history():
    """History lives in docs/notebook/; the reference says what is true now."""
    for page in sorted((ROOT / "docs").glob("*.md")):
        for n, line in enumerate(page.read_text().splitlines(), 1):
            assert not HISTORY.search(line), f"{page.name}:{n}: {line}"
