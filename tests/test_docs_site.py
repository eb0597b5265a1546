"""The documentation site builds with no warning (``mkdocs build --strict``), its generated pages
are up to date, it covers every public module, and the README is the front page it should be."""

from __future__ import annotations

import importlib
import os
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

import mobman
from mobman.experiments import scenario_schema
from mobman.experiments.scenario_reference import scenario_reference_markdown

DOCS = ROOT / "docs"
README = ROOT / "README.md"


def public_modules() -> list[str]:
    found = pkgutil.walk_packages(mobman.__path__, "mobman.")
    return ["mobman"] + sorted(
        m.name for m in found if not any(part.startswith("_") for part in m.name.split("."))
    )


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("mkdocs", reason="mkdocs is in the test and docs extras")
    pytest.importorskip("mkdocstrings")
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "disable",
           "NO_MKDOCS_2_WARNING": "1"}
    p = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"),
         "-d", str(out)], capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    log = p.stdout + p.stderr
    assert p.returncode == 0, log
    assert "WARNING" not in log, log
    return out


def test_the_site_builds_strictly_with_every_page(site: Path) -> None:
    for page in ("index.html", "getting-started/index.html", "own-robots/index.html",
                 "scenario/index.html", "examples/index.html", "api/control/index.html"):
        assert (site / page).is_file(), page
    control = (site / "api/control/index.html").read_text()
    # the API reference renders the docstrings: a method, a property, a NamedTuple field
    for name in ("desired_platform_poses", "max_time_gap", "v_ref_limit_ratio"):
        assert name in control, name
    assert "Alias for field number" not in control


def test_the_api_reference_covers_every_public_module() -> None:
    text = "\n".join(p.read_text() for p in (DOCS / "api").glob("*.md"))
    listed = set(re.findall(r"^::: ([\w.]+)$", text, re.M))
    missing = [m for m in public_modules() if m not in listed]
    assert not missing, missing
    gone = [m for m in listed if importlib.util.find_spec(m) is None]
    assert not gone, gone


def test_the_scenario_reference_is_generated_from_the_schema() -> None:
    page = (DOCS / "scenario.md").read_text()
    assert page == scenario_reference_markdown(), (
        "docs/scenario.md is stale: python -m mobman.experiments.scenario_reference "
        "> docs/scenario.md")
    for section, keys in scenario_schema.SCHEMA.items():
        for key in keys or ():
            if section == "" and (keys[key] is dict or key == "robots"):
                continue
            prefix = {"": "", "robots": "robots.<i>.",
                      "robots.initial": "robots.<i>.initial."}.get(section, f"{section}.")
            assert f"`{prefix}{key}`" in page, (section, key)
    for kind in ("paper", "line", "circle", "lemniscate", "spline"):
        assert f"### `{kind}`" in page
    for key in scenario_schema.QP_OPTIONS:
        assert f"`kinematic.qp.{key}`" in page


def test_user_facing_text_names_no_issue_numbers() -> None:
    for path in [README, *DOCS.glob("*.md")]:
        text = path.read_text()
        assert not re.search(r"\bissues? \d+", text, re.I), path
        assert "README reading note" not in text, path


def test_the_readme_is_a_front_page() -> None:
    text = README.read_text()
    n = len(text.splitlines())
    assert 150 <= n <= 250, n
    # the two commands of the quick start are contract, verbatim
    assert ("python3 -m venv .venv && .venv/bin/pip install -e . && .venv/bin/mobman run "
            "examples/paper_experiment1.toml --out runs/experiment1") in text
    assert ('python3 -m venv .venv && .venv/bin/pip install -q -e ".[test]" && '
            ".venv/bin/python -m pytest -q -n auto --dist loadfile") in text
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if not target.startswith("http"):
            assert (ROOT / target).exists(), target


def test_the_readme_example_runs_as_printed(tmp_path: Path) -> None:
    text = README.read_text()
    code = text.split("## The controller on your own robots", 1)[1].split("```python\n", 1)[1]
    code = code.split("```", 1)[0]
    assert len(code.splitlines()) <= 22
    script = tmp_path / "example.py"
    script.write_text(code)
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=300, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, p.stderr
    m = re.search(r"formation error at 10 s: ([\d.]+) mm", p.stdout)
    assert m, p.stdout
    printed = re.search(r"It prints ([\d.]+) mm", text)
    assert printed and float(m.group(1)) == float(printed.group(1)), (p.stdout, printed)
