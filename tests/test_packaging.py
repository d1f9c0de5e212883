"""The package metadata as the build backend reads it: the license is an SPDX expression (PEP 639), the form
setuptools asks for since 77 (a `{text = ...}` table is deprecated and warned about on every install), and the
build requires a setuptools that reads it."""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import pytest

from l1quad.config import tomllib

ROOT = Path(__file__).resolve().parents[1]
PEP639_SETUPTOOLS = (77, 0)  # the first setuptools that takes `license = "SPDX"` (older ones refuse the string)


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _version(text: str) -> tuple:
    parts = [int(x) for x in re.findall(r"\d+", text)[:2]]
    return tuple(parts + [0] * (2 - len(parts)))


def test_license_is_an_spdx_string_and_the_build_requires_a_setuptools_that_reads_it():
    doc = _pyproject()
    lic = doc["project"]["license"]
    assert isinstance(lic, str) and re.fullmatch(r"[A-Za-z0-9.\-+]+", lic), lic  # one SPDX identifier: MIT
    assert not any(c.startswith("License ::") for c in doc["project"].get("classifiers", ())), \
        "PEP 639: no license classifiers beside an SPDX license"
    floors = [r for r in doc["build-system"]["requires"] if re.match(r"setuptools\b", r)]
    assert floors and ">=" in floors[0], floors
    assert _version(floors[0].split(">=", 1)[1]) >= PEP639_SETUPTOOLS, floors[0]


def test_setuptools_reads_the_metadata_without_a_deprecation_warning():
    setuptools = pytest.importorskip("setuptools")
    if _version(setuptools.__version__) < PEP639_SETUPTOOLS:
        pytest.skip(f"setuptools {setuptools.__version__} here; the build gets >= 77 (build-system.requires)")
    from setuptools.config.pyprojecttoml import apply_configuration
    from setuptools.dist import Distribution

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dist = apply_configuration(Distribution(), str(ROOT / "pyproject.toml"))
    license_warnings = [str(w.message).splitlines()[0] for w in caught if "license" in str(w.message).lower()]
    assert not license_warnings, license_warnings
    assert dist.metadata.license_expression == "MIT"
