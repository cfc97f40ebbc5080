"""The install is reproducible: CI and the README install from one lock."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / ".ci" / "requirements.lock"


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~;\[ ]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def _locked() -> dict[str, str]:
    pins: dict[str, str] = {}
    for line in LOCK.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[name.strip().lower()] = version.split(";")[0].strip()
    return pins


def test_the_lock_pins_every_dependency_the_tests_install() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = list(project["dependencies"])
    for extra in ("dev", "ray"):
        wanted += project["optional-dependencies"][extra]
    pins = _locked()
    missing = sorted({_name(r) for r in wanted} - set(pins))
    assert not missing, f"not in {LOCK.name}: {missing}; run .ci/lock"
    assert pins["torch"] == "2.13.0"


def test_the_package_keeps_ranges_not_pins() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not [r for r in project["dependencies"] if "==" in r]
    assert "torch>=2.2" in project["dependencies"]


def test_readme_commands_install_from_the_lock_and_ci_runs_the_test_command() -> None:
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```\n(python3 -m venv .*?)\n```", readme)
    assert len(blocks) == 2, "the quickstart has exactly two commands"
    demo, tests = blocks
    for command in blocks:
        installs = re.findall(r"pip install [^&]*", command)
        assert installs and all("-c .ci/requirements.lock" in i for i in installs), command
    assert demo.endswith("todo demo")
    assert tests.endswith("python -m pytest")
    assert tests in (ROOT / ".ci" / "run").read_text()
