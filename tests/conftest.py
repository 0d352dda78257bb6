"""Shared fixtures: the real-mesh corpus (skipped when absent) and its manifest."""

import csv
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("CURATION_CORPUS", REPO.parent / "shared" / "corpus"))


def corpus_available() -> bool:
    return (CORPUS / "MANIFEST.csv").is_file()


@pytest.fixture(scope="session")
def corpus_dir() -> Path:
    """The real-mesh corpus folder; tests using it skip when it is absent."""
    if not corpus_available():
        pytest.skip(f"real-mesh corpus not found at {CORPUS} (set CURATION_CORPUS to its folder)")
    return CORPUS


@pytest.fixture(scope="session")
def corpus_manifest(corpus_dir) -> list[dict]:
    with open(corpus_dir / "MANIFEST.csv", newline="") as fh:
        return list(csv.DictReader(fh))
